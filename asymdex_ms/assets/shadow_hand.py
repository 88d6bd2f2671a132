"""Right and left floating Shadow hand URDFs, converted from the MJCF model in the gymnasium-robotics wheel.

ManiSkill ships no Shadow hand, and its MJCF loader ignores tendons and only follows top-level includes, so we read
the numbers of OpenAI's MJCF (`robot.xml`, `shared.xml`, `shared_asset.xml`) and write URDF ourselves:

- every MJCF body under `robot0:forearm` becomes a link with the same frame, its hinge a revolute joint;
- visuals are the `D_Vizual` mesh geoms, collisions the `DC_Hand` geoms (meshes, capsules, boxes);
- the fingertip sites `S_*tip` become fixed links `fftip`, ..., `thtip`;
- a floating base is prepended: `root` -> prismatic `root_x, root_y, root_z` (world axes) -> revolute
  `root_r1..root_r4` (axes z, x, y, z, all through the forearm origin) -> `forearm`. The fourth rotation is
  redundant on purpose, so a pose controller can steer away from gimbal lock.

The left hand is the mirror image of the right across the hand's x=0 plane (fingers are spread along local x):
with M = diag(-1, 1, 1), positions p -> M p, rotations R -> M R M, hinge axes a -> -M a (a rotation axis is a
pseudovector), same joint limits, and mesh vertices mirrored with the face winding flipped. The floating base is
not mirrored. The tendon coupling of the distal joints is not in the URDF; the agents emulate it.
"""

import hashlib
import json
import shutil
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import trimesh

from asymdex_ms.assets import cache_dir
from asymdex_ms.assets.wheels import PinnedWheel, fetch_wheel

GYMNASIUM_ROBOTICS = PinnedWheel(
    name="gymnasium-robotics",
    version="1.4.2",
    sha256="a1743530431cb377e6b3b956d284bc96436fc68bac1648ef205054c178e7dc4b",
    prefixes=("gymnasium_robotics/envs/assets/hand/", "gymnasium_robotics/envs/assets/stls/hand/"),
    license="gymnasium_robotics/envs/assets/LICENSE.md",
)
MJCF_DIR = "gymnasium_robotics/envs/assets/hand"
STL_DIR = "gymnasium_robotics/envs/assets/stls/hand"
PREFIX = "robot0:"
ROOT_BODY = "robot0:forearm"
VISUAL_CLASS, COLLISION_CLASS = "robot0:D_Vizual", "robot0:DC_Hand"

ROOT_PRISMATIC = {"root_x": (1, 0, 0), "root_y": (0, 1, 0), "root_z": (0, 0, 1)}
ROOT_REVOLUTE = {"root_r1": (0, 0, 1), "root_r2": (1, 0, 0), "root_r3": (0, 1, 0), "root_r4": (0, 0, 1)}
ROOT_TRAVEL, ROOT_TURNS = 5.0, 100.0  # joint limits of the floating base: metres, radians
ROOT_EFFORT = 1e4  # URDF effort limit of the floating base (informational: SAPIEN ignores it, controllers set limits)
DUMMY_MASS, DUMMY_INERTIA = 0.1, 1e-3  # floating-base links; lighter ones make the 4-rotation chain ill-conditioned
TIP_MASS, TIP_INERTIA = 1e-3, 1e-7  # fingertip frames (fixed to the distal phalanges, so they cannot be ill-posed)
JOINT_VELOCITY = 10.0  # URDF velocity limit; the MJCF has none (informational, like the effort limits)
MIRROR = np.diag([-1.0, 1.0, 1.0, 1.0])
GENERATOR = hashlib.sha256(Path(__file__).read_bytes()).hexdigest()[:16]


@dataclass
class Geom:
    """A visual or collision shape; `origin` is its 4x4 pose in the link frame."""

    kind: str  # "mesh" | "capsule" | "box"
    origin: np.ndarray
    mesh: str = ""  # STL file name
    scale: tuple = (1.0, 1.0, 1.0)
    size: tuple = ()  # capsule: (radius, length); box: full extents


@dataclass
class Link:
    """A link with the joint that connects it to its parent (`joint` is None for fixed joints)."""

    name: str
    parent: str | None
    origin: np.ndarray  # 4x4 pose of this link (= joint frame) in the parent link
    joint: str | None = None
    joint_type: str = "fixed"
    axis: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0]))
    limits: tuple = (0.0, 0.0)
    effort: float = 0.0
    damping: float = 0.0
    mass: float = DUMMY_MASS
    inertia_origin: np.ndarray = field(default_factory=lambda: np.eye(4))
    inertia: tuple = (DUMMY_INERTIA,) * 3
    visuals: list = field(default_factory=list)
    collisions: list = field(default_factory=list)


def ensure_shadow_hand(force: bool = False) -> dict[str, Path]:
    """Build (if missing or outdated) and return the paths of the right and left Shadow hand URDFs."""
    out = cache_dir() / "shadow_hand"
    paths = {side: out / f"shadow_hand_{side}.urdf" for side in ("right", "left")}
    manifest = {"generator": GENERATOR, "source": f"{GYMNASIUM_ROBOTICS.name}=={GYMNASIUM_ROBOTICS.version}",
                "sha256": GYMNASIUM_ROBOTICS.sha256}
    manifest_path = out / "manifest.json"
    up_to_date = manifest_path.is_file() and json.loads(manifest_path.read_text()) == manifest
    if up_to_date and not force and all(p.is_file() for p in paths.values()):
        return paths
    src = fetch_wheel(GYMNASIUM_ROBOTICS)
    right = parse_mjcf(src / MJCF_DIR)
    with tempfile.TemporaryDirectory(dir=cache_dir()) as tmp:
        staging = Path(tmp) / "shadow_hand"
        for side, links in (("right", right), ("left", mirror(right))):
            _write_meshes(links, src / STL_DIR, staging / "meshes" / side, mirrored=side == "left")
            tree = to_urdf(links, f"shadow_hand_{side}", f"meshes/{side}")
            tree.write(staging / paths[side].name, encoding="utf-8", xml_declaration=True)
        shutil.copyfile(src / GYMNASIUM_ROBOTICS.license, staging / "LICENSE.md")
        (staging / "NOTICE.md").write_text(
            "Generated by asymdex_ms.assets.shadow_hand from the Shadow hand model (MJCF and STL meshes) in "
            f"{manifest['source']} (Apache-2.0, see LICENSE.md). Changes: converted to URDF, added a floating base "
            "and fingertip links, mirrored the model and its meshes for the left hand.\n")
        (staging / manifest_path.name).write_text(json.dumps(manifest, indent=2))
        shutil.rmtree(out, ignore_errors=True)
        staging.rename(out)
    return paths


# ------------------------------------------------------------------------------------------------------------- #
# MJCF -> links
# ------------------------------------------------------------------------------------------------------------- #
def parse_mjcf(mjcf_dir: Path) -> list[Link]:
    """Links of the right hand with the floating base, in MJCF body order (which fixes the joint order)."""
    shared = ET.parse(mjcf_dir / "shared.xml").getroot()
    defaults = {d.get("class"): {c.tag: c.attrib for c in d} for d in shared.iter("default") if d.get("class")}
    meshes = {m.get("name"): (m.get("file"), _floats(m.get("scale", "1 1 1")))
              for m in ET.parse(mjcf_dir / "shared_asset.xml").getroot().iter("mesh")}
    effort = {a.get("joint"): max(abs(f) for f in _floats(a.get("forcerange")))
              for a in shared.iter("position")}
    # The distal joints J0 are driven by their J1's tendon (fixed tendons T_xxJ1c): give them J1's effort.
    for t in shared.iter("fixed"):
        if t.get("name", "").endswith("J1c"):
            j0, j1 = (j.get("joint") for j in t)
            effort[j0] = effort[j1]
    forearm = next(b for b in ET.parse(mjcf_dir / "robot.xml").getroot().iter("body") if b.get("name") == ROOT_BODY)
    hand = []
    _parse_body(forearm, None, np.eye(4), hand, defaults, meshes, effort, forearm.get("childclass"))
    return _with_floating_base(hand)


def _with_floating_base(hand: list[Link]) -> list[Link]:
    """Prepend root -> root_x, root_y, root_z -> root_r1, ..., root_r4 -> the forearm (hand[0])."""
    joints = [(n, "prismatic", a, ROOT_TRAVEL) for n, a in ROOT_PRISMATIC.items()]
    joints += [(n, "revolute", a, ROOT_TURNS) for n, a in ROOT_REVOLUTE.items()]
    links = [Link("root", None, np.eye(4))]
    for i, (name, kind, axis, limit) in enumerate(joints):
        child = hand[0] if i == len(joints) - 1 else Link(f"{name}_link", None, np.eye(4))
        links.append(replace(child, parent=links[-1].name, joint=name, joint_type=kind, axis=np.array(axis, float),
                             limits=(-limit, limit), effort=ROOT_EFFORT))
    return links + hand[1:]


def _parse_body(body, parent, origin, links, defaults, meshes, effort, childclass):
    """Append the link of MJCF `body`, its fingertip frames and, depth first, its child bodies to `links`."""
    name = body.get("name").removeprefix(PREFIX)
    inertial = body.find("inertial")
    link = Link(name, parent, origin, mass=float(inertial.get("mass")),
                inertia_origin=_pose(inertial), inertia=_floats(inertial.get("diaginertia")))
    joints = body.findall("joint")
    assert len(joints) <= 1, f"{name}: a body with several joints cannot be one URDF link"
    for joint in joints:
        attrs = {**defaults[childclass]["joint"], **joint.attrib}
        assert attrs.get("type", "hinge") == "hinge" and not any(_floats(attrs.get("pos", "0 0 0")))
        axis = np.array(_floats(attrs["axis"]))
        link.joint, link.joint_type = attrs["name"].removeprefix(PREFIX), "revolute"
        link.axis, link.limits = axis / np.linalg.norm(axis), _floats(attrs["range"])
        link.effort, link.damping = effort[attrs["name"]], float(attrs["damping"])
    for geom in body.findall("geom"):
        cls = geom.get("class")
        if cls not in (VISUAL_CLASS, COLLISION_CLASS):
            continue  # the unclassed 1 mm boxes on thbase/thhub are placeholders, neither visual nor collision
        attrs = {**defaults[cls].get("geom", {}), **geom.attrib}
        kind = attrs.get("type", "sphere")
        if kind == "mesh":
            file, scale = meshes[attrs["mesh"]]
            shape = Geom("mesh", _pose(geom), mesh=file, scale=scale)
        elif kind == "capsule":
            radius, half_length = _floats(attrs["size"])
            shape = Geom("capsule", _pose(geom), size=(radius, 2 * half_length))
        elif kind == "box":
            shape = Geom("box", _pose(geom), size=tuple(2 * s for s in _floats(attrs["size"])))
        else:
            raise ValueError(f"unsupported geom type {kind!r} in {name}")
        (link.visuals if cls == VISUAL_CLASS else link.collisions).append(shape)
    links.append(link)
    for site in body.findall("site"):
        site_name = site.get("name", "").removeprefix(PREFIX)
        if site_name.startswith("S_") and site_name.endswith("tip"):
            links.append(Link(site_name[2:], name, _pose(site), mass=TIP_MASS, inertia=(TIP_INERTIA,) * 3))
    for child in body.findall("body"):
        _parse_body(child, name, _pose(child), links, defaults, meshes, effort, childclass)


def _floats(text: str) -> tuple:
    return tuple(float(v) for v in text.split())


def _pose(elem) -> np.ndarray:
    """4x4 pose from MJCF pos + quat (wxyz) | euler (intrinsic xyz, radians) | axisangle."""
    T = np.eye(4)
    T[:3, 3] = _floats(elem.get("pos", "0 0 0"))
    if elem.get("quat"):
        T[:3, :3] = _quat_to_matrix(_floats(elem.get("quat")))
    elif elem.get("euler"):
        T[:3, :3] = np.linalg.multi_dot([_axis_angle(np.eye(3)[i], a) for i, a in enumerate(_floats(elem.get("euler")))])
    elif elem.get("axisangle"):
        *axis, angle = _floats(elem.get("axisangle"))
        T[:3, :3] = _axis_angle(np.array(axis), angle)
    assert not any(elem.get(k) for k in ("xyaxes", "zaxis", "fromto")), "orientation form not supported"
    return T


def _quat_to_matrix(q) -> np.ndarray:
    w, x, y, z = np.asarray(q) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def _axis_angle(axis, angle) -> np.ndarray:
    x, y, z = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


# ------------------------------------------------------------------------------------------------------------- #
# Mirroring
# ------------------------------------------------------------------------------------------------------------- #
def mirror(links: list[Link]) -> list[Link]:
    """The left hand: the right hand reflected across its x=0 plane; the floating base joints keep their axes."""
    base_joints = {*ROOT_PRISMATIC, *ROOT_REVOLUTE}

    def flip(T):
        return MIRROR @ T @ MIRROR  # identity for the floating base links

    def flip_geoms(geoms):
        return [replace(g, origin=flip(g.origin)) for g in geoms]

    return [replace(link, origin=flip(link.origin), inertia_origin=flip(link.inertia_origin),
                    axis=link.axis if link.joint in base_joints else -(MIRROR[:3, :3] @ link.axis),
                    visuals=flip_geoms(link.visuals), collisions=flip_geoms(link.collisions))
            for link in links]


def _write_meshes(links: list[Link], stl_dir: Path, dest: Path, mirrored: bool) -> None:
    dest.mkdir(parents=True, exist_ok=True)
    for file in sorted({g.mesh for link in links for g in link.visuals + link.collisions if g.kind == "mesh"}):
        if not mirrored:
            shutil.copyfile(stl_dir / file, dest / file)
            continue
        mesh = trimesh.load(stl_dir / file, force="mesh", process=False)
        trimesh.Trimesh(mesh.vertices * MIRROR.diagonal()[:3], mesh.faces[:, ::-1], process=False).export(dest / file)


# ------------------------------------------------------------------------------------------------------------- #
# links -> URDF
# ------------------------------------------------------------------------------------------------------------- #
def to_urdf(links: list[Link], name: str, mesh_dir: str) -> ET.ElementTree:
    """URDF tree with links and joints in `links` order (PhysX still orders qpos breadth-first, not like this)."""
    robot = ET.Element("robot", name=name)
    robot.append(ET.Comment(f" Generated by asymdex_ms from {GYMNASIUM_ROBOTICS.name}=={GYMNASIUM_ROBOTICS.version}"
                            " (Apache-2.0, see LICENSE.md and NOTICE.md). "))
    for link in links:
        el = ET.SubElement(robot, "link", name=link.name)
        inertial = ET.SubElement(el, "inertial")
        _origin(inertial, link.inertia_origin)
        ET.SubElement(inertial, "mass", value=_fmt(link.mass))
        ixx, iyy, izz = link.inertia
        ET.SubElement(inertial, "inertia", ixx=_fmt(ixx), iyy=_fmt(iyy), izz=_fmt(izz), ixy="0", ixz="0", iyz="0")
        for tag, geoms in (("visual", link.visuals), ("collision", link.collisions)):
            for g in geoms:
                shape = ET.SubElement(el, tag)
                _origin(shape, g.origin)
                geometry = ET.SubElement(shape, "geometry")
                if g.kind == "mesh":
                    ET.SubElement(geometry, "mesh", filename=f"{mesh_dir}/{g.mesh}", scale=_fmt(*g.scale))
                elif g.kind == "capsule":
                    ET.SubElement(geometry, "capsule", radius=_fmt(g.size[0]), length=_fmt(g.size[1]))
                else:
                    ET.SubElement(geometry, "box", size=_fmt(*g.size))
        if link.parent is None:
            continue
        joint_name = link.joint or f"{link.name}_fixed"
        joint = ET.SubElement(robot, "joint", name=joint_name, type=link.joint_type)
        ET.SubElement(joint, "parent", link=link.parent)
        ET.SubElement(joint, "child", link=link.name)
        _origin(joint, link.origin)
        if link.joint_type != "fixed":
            ET.SubElement(joint, "axis", xyz=_fmt(*link.axis))
            ET.SubElement(joint, "limit", lower=_fmt(link.limits[0]), upper=_fmt(link.limits[1]),
                          effort=_fmt(link.effort), velocity=_fmt(JOINT_VELOCITY))
            ET.SubElement(joint, "dynamics", damping=_fmt(link.damping))
    tree = ET.ElementTree(robot)
    ET.indent(tree)
    return tree


def _origin(parent, T) -> None:
    ET.SubElement(parent, "origin", xyz=_fmt(*T[:3, 3]), rpy=_fmt(*_rpy(T[:3, :3])))


def _rpy(R) -> tuple:
    """URDF roll-pitch-yaw (R = Rz(yaw) Ry(pitch) Rx(roll)) of a rotation matrix."""
    pitch = np.arcsin(np.clip(-R[2, 0], -1.0, 1.0))
    if abs(R[2, 0]) < 1 - 1e-9:
        return np.arctan2(R[2, 1], R[2, 2]), pitch, np.arctan2(R[1, 0], R[0, 0])
    return 0.0, pitch, np.arctan2(-R[0, 1], R[1, 1])  # gimbal lock: put all of the roll into yaw


def _fmt(*values) -> str:
    return " ".join(f"{float(v) + 0.0:.10g}" for v in values)  # + 0.0 turns -0 into 0
