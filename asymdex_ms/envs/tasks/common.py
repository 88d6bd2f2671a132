"""What several tasks share: constants, hand orientations, objects and grasp seeds. A task file takes shared
things from here, never from another task file, so that editing one task cannot silently change another."""

import numpy as np
import torch

from asymdex_ms.envs.episode import HandStart
from asymdex_ms.envs.grasps import POWER_GRASP, GraspSeed
from asymdex_ms.geometry.poses import hand_orientation

HALF_PI = np.pi / 2
# Cylinders in SAPIEN run along x; this pose turns them along z.
ALONG_Z = [0.7071068, 0.0, -0.7071068, 0.0]

# Hand orientations, named by where the fingers point and the palm faces.
FINGERS_MINUS_Y_PALM_UP = hand_orientation(fingers=[0, -1, 0], palm=[0, 0, 1])
FINGERS_X_PALM_DOWN = hand_orientation(fingers=[1, 0, 0], palm=[0, 0, -1])

# The open cup standing on a Shadow palm (BlockInCup-v1; Stack-v1's facilitating cup) and the grasp that holds it.
SHADOW_CUP = dict(outer_radius=0.045, inner_radius=0.04, height=0.09, bottom=0.008)
CUP_ON_PALM = GraspSeed(
    # cup axis along the palm normal (the hand's -y), i.e. standing on the palm, mouth up
    object_in_base=[-0.01, -0.057, 0.335, 0.7071068, 0.7071068, 0.0, 0.0],
    close=dict(POWER_GRASP),
)
# Where the facilitating hand holds that cup upright. In the nominal pose (fingers -y, palm up, base at
# [0.55, 0.6, 0.8]) the grasp holds the cup 17.8-18.6 deg off vertical (its axis at [-0.10, 0.30, 0.95]), so the
# hand starts turned back by that tilt about the cup's centre; the cup grasps are made in this pose.
CUP_UPRIGHT_Q = (-0.03606, -0.03606, 0.80649, -0.58905)
CUP_UPRIGHT_P = (0.5479, 0.6065, 0.8937)
CUP_UPRIGHT_START = HandStart(low=CUP_UPRIGHT_P, high=CUP_UPRIGHT_P, q=torch.tensor(CUP_UPRIGHT_Q))

# The bottle lying across a Shadow palm: BottleCap-v1's bottle body and Switch-v1's housing, and its grasp.
BOTTLE_RADIUS, BOTTLE_HALF_LENGTH = 0.042, 0.035
BOTTLE_ACROSS_PALM = GraspSeed(
    # the bottle axis along the hand's x (across the palm), the fingers and thumb around it
    object_in_base=[-0.005, -0.054, 0.382, 0.7071068, 0.0, 0.7071068, 0.0],
    close=dict(
        FFJ2=1.35,
        FFJ1=1.35,
        MFJ2=1.35,
        MFJ1=1.35,
        RFJ2=1.35,
        RFJ1=1.35,
        LFJ2=1.35,
        LFJ1=1.35,
        THJ4=1.0,
        THJ3=0.9,
        THJ1=0.4,
    ),
)

# The arm tasks' open cup (BlockInCupArm-v1; Pour-v1's facilitating cup): the real-world cup's 10 cm inner diameter.
ARM_CUP = dict(outer_radius=0.055, inner_radius=0.05, height=0.08, bottom=0.008)
