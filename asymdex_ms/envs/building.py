"""Scene-building pieces that several tasks share."""
import sapien

from mani_skill.utils.structs.actor import Actor


def mesh_actor(scene, paths: dict, name: str, color, density: float, initial_pose: sapien.Pose) -> Actor:
    """A dynamic actor from ``assets.objects`` paths: the visual mesh and its convex collision parts."""
    builder = scene.create_actor_builder()
    builder.add_multiple_convex_collisions_from_file(str(paths["collision"]), density=density)
    builder.add_visual_from_file(str(paths["visual"]), material=sapien.render.RenderMaterial(base_color=color))
    builder.initial_pose = initial_pose
    return builder.build(name=name)
