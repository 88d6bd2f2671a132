"""Scene-building pieces that several tasks share: a mesh object with concave collision, a passive joint
held in its seat by a detent, and putting an object somewhere at rest."""

import sapien
import torch
from mani_skill.utils.structs.actor import Actor
from mani_skill.utils.structs.articulation_joint import ArticulationJoint
from mani_skill.utils.structs.link import Link
from mani_skill.utils.structs.pose import Pose


def mesh_actor(scene, paths: dict, name: str, color, density: float, initial_pose: sapien.Pose) -> Actor:
    """A dynamic actor from ``assets.objects`` paths: the visual mesh and its convex collision parts."""
    builder = scene.create_actor_builder()
    builder.add_multiple_convex_collisions_from_file(str(paths["collision"]), density=density)
    builder.add_visual_from_file(str(paths["visual"]), material=sapien.render.RenderMaterial(base_color=color))
    builder.initial_pose = initial_pose
    return builder.build(name=name)


def seat_with_detent(joint: ArticulationJoint, force: float, stiffness: float = 5000.0, damping: float = 20.0):
    """Hold a passive joint at 0 (its seat) with a stiff spring whose force is capped at ``force``
    (N, or N m if revolute): it stays put under small loads and gives way to a push or pull
    beyond ``force``, which it then resists with ``force``; let go, it slides back.

    Why a spring: PhysX's joint friction scales with the joint's constraint force, so a 14 g cap slides
    under its own weight even with coefficient 1, and a pure damping drive (Coulomb-like friction) lets
    a 5 g cap in the held bottle creep 1 cm in 0.5 s under the grasp's contact jitter. The spring
    keeps it within 0.1 mm.
    """
    joint.set_drive_properties(stiffness=stiffness, damping=damping, force_limit=force)


def place_at_rest(obj, pose: Pose):
    """Put an actor, or an articulated object by its root link (joints at 0), at ``pose``, at rest."""
    n, device = len(pose.p), pose.p.device
    if isinstance(obj, Link):
        art = obj.articulation
        art.set_root_pose(pose)
        art.set_root_linear_velocity(torch.zeros(n, 3, device=device))
        art.set_root_angular_velocity(torch.zeros(n, 3, device=device))
        art.set_qpos(torch.zeros(n, art.max_dof, device=device))
        art.set_qvel(torch.zeros(n, art.max_dof, device=device))
    else:
        obj.set_pose(pose)
        obj.set_linear_velocity(torch.zeros(n, 3, device=device))
        obj.set_angular_velocity(torch.zeros(n, 3, device=device))
