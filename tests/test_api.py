from pathlib import Path

import armopt


def test_every_exported_name_exists():
    for name in armopt.__all__:
        assert hasattr(armopt, name), f"armopt.__all__ names {name!r} but armopt has no such attribute"


def test_package_is_typed():
    assert (Path(armopt.__file__).parent / "py.typed").is_file()


def test_errors_share_one_base():
    for name in ("InvalidInputError", "RobotModelError", "UnknownNameError", "SceneError", "ProblemFileError"):
        assert issubclass(getattr(armopt, name), armopt.ArmoptError)
