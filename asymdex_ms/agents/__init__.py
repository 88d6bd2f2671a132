"""ManiSkill agents of this package; importing registers them (uids `shadow_hand_right`, `shadow_hand_left`)."""

from asymdex_ms.agents.shadow_hand import ShadowHand, ShadowHandLeft, ShadowHandRight

__all__ = ["ShadowHand", "ShadowHandLeft", "ShadowHandRight"]
