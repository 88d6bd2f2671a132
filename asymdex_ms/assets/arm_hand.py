"""A Kinova Gen3 arm with a hand rigidly mounted at its tool flange, as one URDF.

The arm is ours (`kinova_gen3.py`); the hands are the Allegro and Ability hand URDFs that ship inside the
mani-skill wheel (`mani_skill/assets/robots/`: Allegro with its BSD LICENSE file, the Ability hand under the
wheel's Apache-2.0 license), used from the installed package rather than copied. Both hands' frames have the fingers
along +z and the palm facing +x. The mount puts the hand's wrist on the flange,
fingers out of it (along the flange's z), turned about that axis so that at the paper's default joint angles
(Appendix D: joint 7 at -pi/2 for the dominant arm, 0 for the facilitating one) the dominant palm faces
down and the facilitating palm up. Nothing else changes: the hand's links, joints, inertials and meshes are copied
as they are (mesh paths made absolute, since the file lives in the asset cache).
"""

import hashlib
import math
import xml.etree.ElementTree as ET
from pathlib import Path

from mani_skill import PACKAGE_ASSET_DIR

from asymdex_ms.assets import build_once
from asymdex_ms.assets.kinova_gen3 import ensure_kinova_gen3

# hand -> (URDF under mani_skill/assets/robots, its root link, wrist offset along the fingers (m), mount roll (rad))
HANDS = {
    "allegro_right": ("allegro/allegro_hand_right_glb.urdf", "base_link", 0.095, -math.pi / 2),
    "allegro_left": ("allegro/allegro_hand_left_glb.urdf", "base_link", 0.095, math.pi),
    "ability_left": ("ability_hand/ability_hand_left.urdf", "base_link", 0.0, math.pi),
}
MOUNT_JOINT = "hand_mount"
GENERATOR = hashlib.sha256(Path(__file__).read_bytes()).hexdigest()[:16]


def ensure_arm_hand(hand: str, force: bool = False) -> Path:
    """Build (if missing or outdated) and return the URDF of the Kinova Gen3 arm carrying ``hand``."""
    if hand not in HANDS:
        raise ValueError(f"unknown hand {hand!r}; valid: {sorted(HANDS)}")
    arm = ensure_kinova_gen3()
    hand_urdf = Path(PACKAGE_ASSET_DIR) / "robots" / HANDS[hand][0]
    name = f"kinova_gen3_{hand}"

    def build(folder: Path):
        tree = compose(arm, hand_urdf, *HANDS[hand][1:])
        tree.write(folder / f"{name}.urdf", encoding="utf-8", xml_declaration=True)

    manifest = {
        "generator": GENERATOR,
        "arm": str(arm),
        "hand": str(hand_urdf),
        "hand_sha256": hashlib.sha256(hand_urdf.read_bytes()).hexdigest(),
    }
    return build_once(name, manifest, build, force, outputs=[f"{name}.urdf"]) / f"{name}.urdf"


def compose(arm_urdf: Path, hand_urdf: Path, hand_root: str, wrist_offset: float, roll: float) -> ET.ElementTree:
    """The arm's URDF with the hand's links and joints appended and a fixed joint flange -> hand root."""
    arm = ET.parse(arm_urdf).getroot()
    for mesh in arm.iter("mesh"):  # the arm's meshes are relative to its own folder
        mesh.set("filename", str((arm_urdf.parent / mesh.get("filename")).resolve()))
    hand = ET.parse(hand_urdf).getroot()
    for mesh in hand.iter("mesh"):
        mesh.set("filename", str((hand_urdf.parent / mesh.get("filename")).resolve()))
    arm.append(ET.Comment(f" Hand: {hand_urdf} (from the mani-skill wheel). "))
    for element in hand:
        if element.tag in ("link", "joint", "material"):
            arm.append(element)
    mount = ET.SubElement(arm, "joint", name=MOUNT_JOINT, type="fixed")
    ET.SubElement(mount, "parent", link="tool_flange")
    ET.SubElement(mount, "child", link=hand_root)
    ET.SubElement(mount, "origin", xyz=f"0 0 {wrist_offset}", rpy=f"0 0 {roll}")
    tree = ET.ElementTree(arm)
    ET.indent(tree)
    return tree
