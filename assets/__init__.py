"""The robots and scenes armopt ships, installed with it as the package ``armopt_assets``
(this folder; see :mod:`armopt.assets` for the API)."""
