"""Procedural task objects: meshes built with trimesh, concave collision from a coacd decomposition.

Each builder returns paths to a visual mesh and a collision file with one `o` group per
convex part (SAPIEN loads them with ``add_multiple_convex_collisions_from_file``). Results are
cached under ``cache_dir()/objects`` keyed by the shape parameters, since coacd takes seconds.
"""

import hashlib
import json

import trimesh

from asymdex_ms.assets import cache_dir

COACD_THRESHOLD = 0.04


def _cached(kind: str, params: dict, build) -> dict:
    key = hashlib.sha1(json.dumps([kind, params, COACD_THRESHOLD], sort_keys=True).encode()).hexdigest()[:12]
    folder = cache_dir() / "objects" / f"{kind}_{key}"
    paths = {"visual": folder / "visual.obj", "collision": folder / "collision.obj"}
    if not all(p.exists() for p in paths.values()):
        folder.mkdir(parents=True, exist_ok=True)
        visual, parts = build(**params)
        visual.export(paths["visual"])
        tmp = folder / "collision.tmp.obj"
        trimesh.Scene(parts).export(tmp, file_type="obj")  # one `o` group per convex part
        tmp.replace(paths["collision"])  # written last and atomically: its presence marks a complete entry
    return paths


def _decompose(mesh: trimesh.Trimesh) -> list:
    import coacd

    coacd.set_log_level("error")
    parts = coacd.run_coacd(coacd.Mesh(mesh.vertices, mesh.faces), threshold=COACD_THRESHOLD, seed=0)
    return [trimesh.Trimesh(v, f) for v, f in parts]


def _open_cup(outer_radius, inner_radius, height, bottom, handle=None):
    """A cup standing on z=-height/2, open at z=+height/2, centred on the origin. ``handle`` =
    (length, width, thickness): a flat bar along -x, its top flush with the rim (a measuring cup)."""
    outer = trimesh.creation.cylinder(radius=outer_radius, height=height, sections=48)
    if handle:
        length, width, thickness = handle
        bar = trimesh.creation.box([length, width, thickness])
        bar.apply_translation([-(inner_radius + length / 2), 0, (height - thickness) / 2])
        outer = outer.union(bar)
    inner = trimesh.creation.cylinder(radius=inner_radius, height=height, sections=48)
    inner.apply_translation([0, 0, bottom])
    cup = outer.difference(inner)
    return cup, _decompose(cup)


def cup(outer_radius: float, inner_radius: float, height: float, bottom: float, handle: tuple = None) -> dict:
    """Paths of an open cup's visual mesh and its convex collision parts (see ``_open_cup``)."""
    params = dict(outer_radius=outer_radius, inner_radius=inner_radius, height=height, bottom=bottom)
    if handle:
        params["handle"] = list(handle)
    return _cached("cup", params, _open_cup)
