"""The files a URDF needs, found as armopt resolves them: for uploading a robot to a server.

A robot laid out as ROS packages (``pkg/urdf/robot.urdf`` naming ``package://pkg/meshes/arm.dae``)
is uploaded as exactly the files its URDF references — collision and visual meshes, and the
textures and material files those meshes name — each keyed as the URDF names it
(``pkg/meshes/arm.dae``), so the server finds them with the same rules. A mesh named by an absolute
path or outside the URDF's folder is keyed under ``_files/`` and its name rewritten in the URDF
that is sent.
"""

from __future__ import annotations

import hashlib
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath

from armopt.collision.geometry import MeshResolver
from armopt.errors import RobotModelError


@dataclass
class RobotFiles:
    """What to upload: the URDF text (mesh names rewritten where needed) and the files by key."""

    urdf: str
    files: dict[str, Path] = field(default_factory=dict)
    missing: list[str] = field(default_factory=list)  # mesh names that resolve to no file

    @property
    def size(self) -> int:
        return sum(p.stat().st_size for p in self.files.values())


def referenced_files(urdf_path: str | Path, package_dirs=(), *, urdf_text: str | None = None) -> RobotFiles:
    """Every file ``urdf_path``'s meshes need (see the module docstring)."""
    urdf_path = Path(urdf_path)
    text = urdf_text if urdf_text is not None else urdf_path.read_bytes().decode("utf-8")
    if isinstance(package_dirs, (str, Path)):
        package_dirs = [package_dirs]
    resolver = MeshResolver(urdf_path.parent, tuple(Path(p) for p in package_dirs))
    try:
        root = ET.fromstring(text.encode("utf-8"))
    except ET.ParseError as exc:
        raise RobotModelError(f"malformed URDF {urdf_path.name}: {exc}") from exc
    out = RobotFiles(text)
    renames: dict[str, str] = {}
    for el in root.iter("mesh"):
        name = el.get("filename")
        if not name or name in renames:
            continue
        try:
            path = resolver.resolve(name)
        except RobotModelError:
            out.missing.append(name)
            continue
        key = _key(name, path)
        renames[name] = key
        out.files[key] = path
        for extra in _companions(path):
            out.files.setdefault(str(PurePosixPath(key).parent / extra.relative_to(path.parent).as_posix()), extra)
    for name, key in renames.items():
        if key != _plain(name):
            out.urdf = out.urdf.replace(f'"{name}"', f'"{key}"').replace(f"'{name}'", f"'{key}'")
    return out


def _plain(name: str) -> str:
    for scheme in ("package://", "file://"):
        if name.startswith(scheme):
            return name[len(scheme) :]
    return name


def _key(name: str, path: Path) -> str:
    """The file's key on the server: the name as the URDF writes it where that stays inside the
    robot's folder, else a key under ``_files/`` (the URDF is rewritten to it)."""
    plain = PurePosixPath(_plain(name))
    if not name.startswith("file://") and not plain.is_absolute() and ".." not in plain.parts:
        return plain.as_posix()
    digest = hashlib.sha256(str(path).encode()).hexdigest()[:10]
    return f"_files/{digest}/{path.name}"


_DAE_IMAGE = re.compile(rb"<init_from>([^<]+)</init_from>")
_OBJ_MTL = re.compile(rb"^mtllib\s+(.+?)\s*$", re.M)
_MTL_MAP = re.compile(rb"^\s*map_\w+\s+(?:-\S+\s+\S+\s+)*(.+?)\s*$", re.M)


def _companions(mesh: Path) -> list[Path]:
    """Textures and material files a mesh names, beside or below it."""
    try:
        data = mesh.read_bytes()
    except OSError:
        return []
    names: list[bytes] = []
    suffix = mesh.suffix.lower()
    if suffix == ".dae":
        names = _DAE_IMAGE.findall(data)
    elif suffix == ".obj":
        for mtl in _OBJ_MTL.findall(data):
            names.append(mtl)
            try:
                names += _MTL_MAP.findall((mesh.parent / mtl.decode(errors="replace")).read_bytes())
            except OSError:
                pass
    out = []
    for raw in names:
        rel = raw.decode(errors="replace").strip()
        if rel.startswith("file://"):
            rel = rel[len("file://") :]
        p = (mesh.parent / rel).resolve()
        if p.is_file() and mesh.parent.resolve() in p.parents:
            out.append(p)
    return out
