"""Rewrite the build-machine include paths baked into the ROS 2 wheels' CMake exports.

The PyPI ROS 2 wheels were built in a manylinux container; their exported CMake targets
(``$VIRTUAL_ENV/share/*/cmake/*Export.cmake``) name that container's Python and numpy include
folders (``/opt/python/cp311-cp311/...``). CMake's generate step fails on any interface
package until those point at this venv's Python and numpy. Idempotent: a second run changes
nothing and says so.
"""

from __future__ import annotations

import argparse
import sys
import sysconfig
from pathlib import Path

BUILD_PYTHON_INCLUDE = "/opt/python/cp311-cp311/include/python3.11"
BUILD_NUMPY_INCLUDE = "/opt/python/cp311-cp311/lib/python3.11/site-packages/numpy/_core/include"


def local_include_dirs() -> tuple[str, str]:
    """Return (python include dir, numpy include dir) of the running interpreter."""
    import numpy  # imported here: only the setup step needs it

    return sysconfig.get_paths()["include"], numpy.get_include()


def fix_exports(prefix: Path) -> list[Path]:
    """Rewrite every CMake file under ``prefix/share`` naming the build container's folders.

    Returns the files changed. Raises FileNotFoundError if the prefix has no ``share``.
    """
    share = prefix / "share"
    if not share.is_dir():
        raise FileNotFoundError(f"{share}: no ROS prefix here (are the ROS 2 wheels installed?)")
    py_inc, np_inc = local_include_dirs()
    changed: list[Path] = []
    for path in sorted(share.glob("*/cmake/*.cmake")):
        text = path.read_text(encoding="utf-8")
        if "/opt/python/cp311-cp311" not in text:
            continue
        new = text.replace(BUILD_NUMPY_INCLUDE, np_inc).replace(BUILD_PYTHON_INCLUDE, py_inc)
        if new != text:
            path.write_text(new, encoding="utf-8")
            changed.append(path)
    return changed


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--prefix", type=Path, default=Path(sys.prefix),
                        help="ROS prefix to fix (default: this interpreter's venv)")
    args = parser.parse_args(argv)
    try:
        changed = fix_exports(args.prefix)
    except FileNotFoundError as exc:
        print(f"fix_wheel_cmake: {exc}", file=sys.stderr)
        return 1
    print(f"fix_wheel_cmake: {len(changed)} CMake export file(s) rewritten under {args.prefix}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
