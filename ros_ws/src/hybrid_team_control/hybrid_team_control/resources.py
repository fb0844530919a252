"""Where the installed data of the workspace's packages is: `share/<pkg>/` of an install prefix.

`colcon build`, `pip install` and the Docker image install the data next to the code, the ROS 2 way
(setup.py `data_files`, rosidl's CMake install):

    <prefix>/share/hybrid_team_control/scenarios/paper.yaml      the scenarios
    <prefix>/share/hybrid_team_control/design/paper.yaml         the design configuration
    <prefix>/share/hybrid_team_control/design/gains/*.npz        the certified gains (and agents/)
    <prefix>/share/hybrid_team_control/urdf/biped.urdf           the biped URDF
    <prefix>/share/hybrid_team_msgs/msg/*.msg                    the message definitions

A share directory is looked up, in this order, through
1. the ament index: `ament_index_python` (the resource marker under `$AMENT_PREFIX_PATH`, which
   `source install/setup.bash` sets); without ament_index_python the same marker is read directly;
2. the installed distribution's own record of its data files (`importlib.metadata`: where pip or
   setuptools put `share/<pkg>/package.xml`);
3. the install prefix of this package's code: `<prefix>/lib/python3.X/site-packages/<pkg>` (colcon,
   `pip install --prefix`, a venv, Debian's `dist-packages`) -> `<prefix>/share/<pkg>`;
4. `sys.prefix/share/<pkg>` (the interpreter's own prefix, e.g. the venv `./run` builds the
   messages into).

Only a directory holding the package's `package.xml` counts. Running from the source checkout (an
editable install) the repository itself is the data root (`source_roots`); the installed copies
then come after it. Light on purpose: the launch files import it through runtime.scenario.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

PACKAGE = "hybrid_team_control"
_PKG_DIR = Path(__file__).resolve().parent          # .../hybrid_team_control (the Python package)
_MARKER = Path("share") / "ament_index" / "resource_index" / "packages"


def _unique(paths) -> list:
    out, seen = [], set()
    for p in paths:
        key = os.path.normcase(os.path.abspath(p))
        if key not in seen:
            seen.add(key)
            out.append(Path(p))
    return out


def _ament_prefixes(package: str) -> list:
    """Prefixes of $AMENT_PREFIX_PATH that register `package` in the ament index."""
    if not os.environ.get("AMENT_PREFIX_PATH"):
        return []
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_prefix
    except ImportError:
        return [Path(p) for p in os.environ["AMENT_PREFIX_PATH"].split(os.pathsep)
                if p and (Path(p) / _MARKER / package).is_file()][:1]
    try:
        return [Path(get_package_prefix(package))]
    except (PackageNotFoundError, ValueError, LookupError):
        return []


def _distribution_share(package: str) -> list:
    """`share/<package>` as recorded by the installed distribution (pip's RECORD, egg-info's
    installed-files.txt), if the distribution installed its package.xml there."""
    try:
        from importlib import metadata
        dist = metadata.distribution(package)
        files = dist.files or []
    except Exception:                        # noqa: BLE001 - not installed, or no file record
        return []
    tail = ("share", package, "package.xml")
    for f in files:
        if tuple(f.parts[-3:]) == tail:
            return [Path(dist.locate_file(f)).resolve().parent]
    return []


def install_prefix(module_dir: Path | str = _PKG_DIR) -> Path | None:
    """The install prefix of a Python package directory installed under
    `<prefix>/lib[64]/python3[.X]/{site,dist}-packages/` (None elsewhere, e.g. a source tree)."""
    d = Path(module_dir)
    site = d.parent
    if site.name not in ("site-packages", "dist-packages"):
        return None
    pyver, lib = site.parent, site.parent.parent
    if not pyver.name.startswith("python") or lib.name not in ("lib", "lib64"):
        return None
    return lib.parent


def share_roots() -> list:
    """`<prefix>/share` of every install prefix that may hold the workspace's data, most specific
    first: the ament prefixes, this package's own install prefix, sys.prefix."""
    roots = [Path(p) / "share" for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    own = install_prefix()
    if own is not None:
        roots.append(own / "share")
    roots.append(Path(sys.prefix) / "share")
    return _unique(roots)


def share_dirs(package: str = PACKAGE) -> list:
    """Every installed `share/<package>` directory found (see the module doc for the order)."""
    cands = [p / "share" / package for p in _ament_prefixes(package)]
    cands += _distribution_share(package)
    cands += [r / package for r in share_roots()]
    return [p for p in _unique(cands) if (p / "package.xml").is_file()]


def share_dir(package: str = PACKAGE) -> Path | None:
    """The installed `share/<package>` directory, or None (e.g. an editable install)."""
    found = share_dirs(package)
    return found[0] if found else None


def source_roots() -> list:
    """When this package runs from the source checkout (`<root>/ros_ws/src/hybrid_team_control/
    hybrid_team_control`, an editable install): the package's source folder (what `share/<pkg>`
    mirrors: scenarios/), then the folders the repository's relative data paths are written
    against, nearest first (`ros_ws/src`, `ros_ws`, the repository root with design/). Empty for an
    installed package."""
    pkg_src = _PKG_DIR.parent
    if not ((pkg_src / "package.xml").is_file() and (pkg_src / "setup.py").is_file()):
        return []
    return [pkg_src, *list(pkg_src.parents)[:3]]


def data_roots(package: str = PACKAGE) -> list:
    """Folders a relative data path (e.g. a scenario's `gains: {dir: design/gains}`) is tried
    against after the scenario's own folder and the working directory: the source checkout (when
    running from it), then the installed share directories."""
    return _unique([*source_roots(), *share_dirs(package)])


def find_data(relative, package: str = PACKAGE) -> Path:
    """The first existing `<root>/<relative>` of `data_roots`; FileNotFoundError naming every
    place searched."""
    rel = Path(relative)
    roots = data_roots(package)
    for root in roots:
        if (root / rel).exists():
            return (root / rel).resolve()
    raise FileNotFoundError(
        f"{rel}: not found in the installed share/{package} nor a source checkout; searched "
        + (", ".join(str(r / rel) for r in roots) or "nothing (no install prefix found)")
        + ". Install the package (colcon build / pip install) or source its setup script")
