"""Command line: `python -m terrains export --out terrain.usd [--rows --cols --types --seed --resolution]`."""

from __future__ import annotations

import dataclasses

import tyro

from terrains.grid import HIMLOCO_PROPORTIONS, GridConfig, build_grid


@dataclasses.dataclass
class Export:
    """Build a terrain grid and write it as USD."""

    out: str = "terrain.usd"
    """Output file (.usd, .usda or .usdc)."""
    rows: int = 10
    """Difficulty levels."""
    cols: int = 20
    """Columns (types by proportion)."""
    types: tuple[str, ...] = tuple(HIMLOCO_PROPORTIONS)
    """Tile types, equal shares (names: see terrains.grid.TYPE_NAMES)."""
    seed: int = 0
    """Seed."""
    resolution: float = 0.05
    """Heightfield spacing (m)."""
    border: float = 25.0
    """Flat border (m)."""
    mesh_path: str | None = None
    """Mesh file for the "mesh" type."""
    authored: bool = True
    """Also write the authored tile meshes."""


@dataclasses.dataclass
class Bench:
    """Measure the resolution choice (riser error, physics cost) and grid build times."""

    worlds: int = 64
    """MuJoCo Warp worlds per physics measurement."""
    steps: int = 200
    """Physics steps per measurement (after compilation)."""


def main(cmd: Export | Bench) -> None:
    if isinstance(cmd, Bench):
        from terrains.bench import run

        run(cmd.worlds, cmd.steps)
        return
    from terrains.usd_export import export_usd

    if list(cmd.types) == list(HIMLOCO_PROPORTIONS):
        props = dict(HIMLOCO_PROPORTIONS)
    else:
        props = {t: 1.0 / len(cmd.types) for t in cmd.types}
    cfg = GridConfig(rows=cmd.rows, cols=cmd.cols, border=cmd.border, resolution=cmd.resolution,
                     proportions=props, seed=cmd.seed)  # fmt: skip
    cfg.types.mesh_path = cmd.mesh_path
    grid = build_grid(cfg)
    export_usd(grid, cmd.out, authored=cmd.authored)
    nrow, ncol = grid.heights.shape
    print(f"built {cmd.rows} x {cmd.cols} tiles in {grid.build_seconds:.2f} s; wrote {cmd.out} "
          f"({nrow} x {ncol} heightfield samples)")  # fmt: skip


if __name__ == "__main__":
    main(tyro.extras.subcommand_cli_from_dict({"export": Export, "bench": Bench}))
