"""Build, check and clean the mesh assets of ``envs.meshes``: the shipped decompositions and the user cache.

    python -m analysis.build_meshes --check                 # are the shipped assets what the generators make?
    python -m analysis.build_meshes --rebuild               # regenerate and decompose all 20 (CoACD, minutes)
    python -m analysis.build_meshes --rebuild --only mug tray
    python -m analysis.build_meshes --clear-cache           # delete the cached decompositions of user meshes

Exit status: 0, or 1 when ``--check`` finds a stale or missing asset. ``envs.meshes`` (trimesh, CoACD) is
imported only when the command runs, so that ``--help`` answers at once.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path

from tactile_bayes.cli import ArgumentError, require, run

PROG = "python -m analysis.build_meshes"


@dataclasses.dataclass
class Args:
    rebuild: bool = False
    """regenerate and decompose the shipped meshes (CoACD: seconds per mesh)"""
    only: tuple[str, ...] | None = None
    """restrict --rebuild to these mesh names (default: all, envs.meshes.MESH_NAMES)"""
    check: bool = False
    """check the shipped assets against the generators"""
    out: Path | None = None
    """output folder for --rebuild (default: the shipped assets' folder, envs/assets/meshes)"""
    clear_cache: bool = False
    """delete the cached decompositions of user meshes (under $TACTILE_BAYES_CACHE, default
    ~/.cache/tactile_bayes)"""


def build_meshes(args: Args) -> int:
    """Do what ``args`` asks, in the order clear-cache, rebuild, check; returns the exit status."""
    require(args.only is None or args.rebuild, "--only: restricts --rebuild; add --rebuild")
    require(
        args.rebuild or args.check or args.clear_cache,
        "nothing to do: expected at least one of --rebuild, --check, --clear-cache",
    )
    from envs import meshes

    if args.clear_cache:
        removed = meshes.clear_cache()
        print(f"removed {len(removed)} cached decomposition(s) from {meshes.cache_dir() / 'meshes'}")
    if args.rebuild:
        unknown = [n for n in args.only or () if n not in meshes.MESH_NAMES]
        if unknown:
            raise ArgumentError(
                f"--only: unknown mesh(es) {unknown}; expected some of {list(meshes.MESH_NAMES)}"
            )
        meshes.rebuild(args.only, out_dir=meshes.ASSET_DIR if args.out is None else args.out)
    if args.check:
        stale = meshes.stale_assets()
        paths = [meshes.asset_path(n) for n in meshes.MESH_NAMES]
        total = sum(p.stat().st_size for p in paths if p.exists())
        current = len(meshes.MESH_NAMES) - len(stale)
        print(f"{current}/{len(meshes.MESH_NAMES)} assets current, {total / 1024:.0f} KiB in all")
        if stale:
            print("stale or missing: " + ", ".join(stale))
            return 1
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """The command line (``argv``, default ``sys.argv[1:]``): parse it into :class:`Args` and run it."""
    return run(build_meshes, Args, prog=PROG, argv=argv, description=__doc__.split("\n\n")[0])


if __name__ == "__main__":
    raise SystemExit(main())
