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
import os
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath

from armopt.errors import RobotModelError

#: How many folders above a URDF are searched for the package a ``package://`` name names.
_PACKAGE_DEPTH = 3


class MeshResolver:
    """Maps URDF mesh file names onto files, only ever inside the allowed roots.

    ``package://pkg/sub/file`` is looked up as ``<root>/pkg/sub/file`` and ``<root>/sub/file`` for every
    package dir, and as ``<pkg>/sub/file`` where a folder named ``pkg`` holds the URDF (a URDF in its
    ROS package); ``file://`` and plain paths are taken relative to the URDF's folder. A name that
    resolves outside the URDF folder and the package dirs is refused.
    """

    def __init__(self, urdf_dir: Path | None, package_dirs: tuple[Path, ...]):
        self.urdf_dir = urdf_dir.resolve() if urdf_dir is not None else None
        self.package_dirs = tuple(p.resolve() for p in package_dirs)
        # A URDF inside its ROS package (pkg/urdf/robot.urdf): the folders above it name packages too.
        self._ancestors = tuple(self.urdf_dir.parents)[:_PACKAGE_DEPTH] if self.urdf_dir is not None else ()
        self.roots = tuple(r for r in (self.urdf_dir, *self.package_dirs) if r is not None)

    def resolve(self, filename: str) -> Path:
        candidates: list[Path] = []
        if filename.startswith("package://"):
            rest = filename[len("package://") :]
            parts = Path(rest).parts
            for root in self.package_dirs + ((self.urdf_dir,) if self.urdf_dir else ()):
                candidates.append(root / rest)
                if len(parts) > 1:
                    candidates.append(root.joinpath(*parts[1:]))
            for folder in self._ancestors:
                if len(parts) > 1 and folder.name == parts[0] and folder not in self.roots:
                    self.roots = (*self.roots, folder)  # the URDF's own package: allowed
                if len(parts) > 1 and folder.name == parts[0]:
                    candidates.append(folder.joinpath(*parts[1:]))
        else:
            name = filename[len("file://") :] if filename.startswith("file://") else filename
            p = Path(name)
            if p.is_absolute():
                candidates.append(p)
            else:
                for root in self.roots:
                    candidates.append(root / p)
        for cand in candidates:
            real = Path(os.path.realpath(cand))
            if not any(real == root or root in real.parents for root in self.roots):
                continue
            if real.is_file():
                return real
        roots = ", ".join(str(r) for r in self.roots) or "(none: pass package_dirs or load the URDF from a file)"
        raise RobotModelError(f"mesh {filename!r} not found inside the allowed roots: {roots}")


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
    try:
        text = urdf_text if urdf_text is not None else urdf_path.read_bytes().decode("utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise RobotModelError(f"cannot read robot file: {exc}") from exc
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
