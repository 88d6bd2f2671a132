"""The arm IK for one env, in torch ops and on SAPIEN's pinocchio, side by side: `python baselines/ik_backends.py`.

For each arm hand, random joint values within 1.5 rad of zero and a target a control step away ("step": up to
2 mm and 0.01 rad, mostly one iteration, as in the tasks) or further ("far": up to 10 cm and 0.5 rad, several
iterations), one env's ``ArmChain.solve`` is timed both ways on one thread: the batched torch solve (what the GPU
sim runs) and the pinocchio one (what the CPU sim's single env runs). Reported: the median microseconds a solve of
each kind, and the largest difference between the two results (joint values, reached position, position error).
Then, for the batched path, the forward kinematics and Jacobian that each damped-least-squares step takes, at 1 and
1024 envs: ours against pytorch_kinematics (what ManiSkill's IK controllers use on the GPU), here on the CPU.
"""

import contextlib
import functools
import io
import json
import sys
import time

import pytorch_kinematics
import torch

from asymdex_ms.agents.arm_kinematics import ArmChain
from asymdex_ms.agents.kinova_gen3 import IK_TOLERANCE, KinovaGen3AbilityLeft, KinovaGen3AllegroRight
from asymdex_ms.assets.arm_hand import ensure_arm_hand
from asymdex_ms.geometry import se3


def cases(chain: ArmChain, n: int, seed: int):
    g = torch.Generator().manual_seed(seed)
    for k in range(n):
        kind, scale = ("far", 50.0) if k % 2 else ("step", 1.0)
        q = torch.maximum(torch.minimum((torch.rand(1, 7, generator=g) * 2 - 1) * 1.5, chain.upper), chain.lower)
        p, R, _, _ = chain.forward(q)
        turn = se3.quaternion_to_matrix(
            se3.axis_angle_to_quaternion((torch.rand(1, 3, generator=g) * 2 - 1) * 0.01 * scale)
        )
        yield kind, (q, p + (torch.rand(1, 3, generator=g) * 2 - 1) * 0.002 * scale, turn @ R)


def median_us(fn, repeats: int) -> float:
    """Median microseconds of ``fn()`` over ``repeats`` calls, after one untimed."""
    fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return sorted(times)[len(times) // 2] * 1e6


def measure(n: int = 100, repeats: int = 20, seed: int = 0) -> list:
    torch.set_num_threads(1)
    rows = []
    for agent in (KinovaGen3AllegroRight, KinovaGen3AbilityLeft):
        chain = ArmChain(ensure_arm_hand(agent.hand), agent.base_link_name)
        us = {(kind, way): [] for kind in ("step", "far") for way in ("torch", "pinocchio")}
        worst = dict(joints_rad=0.0, position_m=0.0, position_error_m=0.0)
        for kind, args in cases(chain, n, seed):
            results = {}
            for way, solve in (("torch", chain._solve_batched), ("pinocchio", chain._solve_one)):
                run = functools.partial(solve, *args, iters=5, tolerance=IK_TOLERANCE, damping=0.05)
                us[kind, way].append(median_us(run, repeats))
                results[way] = run()
            a, b = results["torch"], results["pinocchio"]
            for key, i in (("joints_rad", 0), ("position_m", 1), ("position_error_m", 3)):
                worst[key] = max(worst[key], (a[i] - b[i]).abs().max().item())
        row = dict(hand=agent.hand, largest_difference=worst)
        for (kind, way), times in us.items():
            row[f"{kind}_{way}_us"] = sorted(times)[len(times) // 2]
        rows.append(row)
        print(
            f"{agent.hand}: a step's solve, torch {row['step_torch_us']:.0f} us, pinocchio "
            f"{row['step_pinocchio_us']:.0f} us; far, torch {row['far_torch_us']:.0f} us, pinocchio "
            f"{row['far_pinocchio_us']:.0f} us; largest difference: joints {worst['joints_rad']:.1e} rad, "
            f"position {worst['position_m']:.1e} m",
            flush=True,
        )
    return rows


def batched_kinematics(repeats: int = 50) -> list:
    """Microseconds for one forward kinematics and Jacobian of the dominant arm, ours and pytorch_kinematics'."""
    urdf = ensure_arm_hand(KinovaGen3AllegroRight.hand)
    chain = ArmChain(urdf, KinovaGen3AllegroRight.base_link_name)
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):  # its URDF notes
        other = pytorch_kinematics.build_serial_chain_from_urdf(
            urdf.read_bytes(), end_link_name=KinovaGen3AllegroRight.base_link_name
        )
    assert other.get_joint_parameter_names() == chain.joint_names

    def ours(q):
        p, _, axes, points = chain.forward(q)
        return chain.jacobian(p, axes, points)

    rows = []
    for n in (1, 1024):
        q = torch.rand(n, 7, generator=torch.Generator().manual_seed(n)) * 2 - 1
        row = dict(
            envs=n,
            ours_us=median_us(lambda q=q: ours(q), repeats),
            pytorch_kinematics_us=median_us(lambda q=q: (other.forward_kinematics(q), other.jacobian(q)), repeats),
            jacobian_difference=(ours(q) - other.jacobian(q)).abs().max().item(),
        )
        rows.append(row)
        print(
            f"FK + Jacobian, {n} envs: ours {row['ours_us']:.0f} us, pytorch_kinematics "
            f"{row['pytorch_kinematics_us']:.0f} us (Jacobians differ by {row['jacobian_difference']:.1e})",
            flush=True,
        )
    return rows


if __name__ == "__main__":
    result = dict(one_env_solve=measure(), batched_kinematics=batched_kinematics())
    if len(sys.argv) > 1:
        with open(sys.argv[1], "w") as f:
            json.dump(result, f, indent=1)
