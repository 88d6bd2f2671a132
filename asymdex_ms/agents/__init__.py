"""ManiSkill agents of this package; importing registers them: the floating Shadow hands (`shadow_hand_right`,
`shadow_hand_left`) and the Kinova Gen3 arms with hands (`kinova_gen3_allegro`, `kinova_gen3_ability`,
`kinova_gen3_allegro_left`)."""

from asymdex_ms.agents.kinova_gen3 import KinovaGen3AbilityLeft, KinovaGen3AllegroLeft, KinovaGen3AllegroRight
from asymdex_ms.agents.shadow_hand import ShadowHand, ShadowHandLeft, ShadowHandRight

__all__ = [
    "ShadowHand",
    "ShadowHandLeft",
    "ShadowHandRight",
    "KinovaGen3AllegroRight",
    "KinovaGen3AbilityLeft",
    "KinovaGen3AllegroLeft",
]
