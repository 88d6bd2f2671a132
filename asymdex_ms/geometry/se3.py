"""Batched SE(3)/SO(3) helpers on torch tensors (quaternions are wxyz, as in SAPIEN/ManiSkill).

Poses are passed as (p, q) pairs of shape (N, 3) and (N, 4). The log/exp maps give a proper
difference of two poses (no Euler-angle subtraction) and let a displacement be scaled: T**c = exp(c log T).
These run every control step, so each is a handful of tensor ops: the quaternion product and the
quaternion -> matrix map are products with constant tensors.
"""

import torch


def _hamilton() -> torch.Tensor:
    """H[i, j, k]: (a * b)_k = sum_ij a_i b_j H[i, j, k], from a * b = (wa wb - ua.ub, wa ub + wb ua + ua x ub)."""
    H = torch.zeros(4, 4, 4)
    for i in range(4):
        for j in range(4):
            a, b = torch.eye(4)[i], torch.eye(4)[j]
            H[i, j, 0] = a[0] * b[0] - a[1:] @ b[1:]
            H[i, j, 1:] = a[0] * b[1:] + b[0] * a[1:] + torch.linalg.cross(a[1:], b[1:])
    return H


def _rotation_basis() -> torch.Tensor:
    """C[a, b, i, j]: R_ij = sum_ab q_a q_b C[a, b, i, j] for a unit quaternion q."""
    C = torch.zeros(4, 4, 3, 3)
    for a in range(4):
        e = torch.zeros(4)
        e[a] = 1
        for b in range(4):
            f = torch.zeros(4)
            f[b] = 1
            # R(q) = (w^2 - |u|^2) I + 2 u u^T + 2 w [u]x, bilinear in q
            w1, u1, w2, u2 = e[0], e[1:], f[0], f[1:]
            C[a, b] = (
                (w1 * w2 - u1 @ u2) * torch.eye(3)
                + (torch.outer(u1, u2) + torch.outer(u2, u1))
                + (w1 * skew(u2[None])[0] + w2 * skew(u1[None])[0])
            )
    return C


def skew(w: torch.Tensor) -> torch.Tensor:
    """(N, 3) -> (N, 3, 3) cross-product matrices."""
    z = torch.zeros_like(w[:, 0])
    return torch.stack([z, -w[:, 2], w[:, 1], w[:, 2], z, -w[:, 0], -w[:, 1], w[:, 0], z], dim=-1).view(-1, 3, 3)


_H = _hamilton()
_C = _rotation_basis()
_CONJ = torch.tensor([1.0, -1.0, -1.0, -1.0])
_EYE3 = torch.eye(3)
_SKEW_ROWS, _SKEW_COLS = torch.tensor([2, 0, 1]), torch.tensor([1, 2, 0])  # (R - R^T)[i, j] = 2 sin(a) axis
_COPIES = {}


def on(constant: torch.Tensor, like: torch.Tensor, dtype=None) -> torch.Tensor:
    """A module constant on ``like``'s device (in ``like``'s dtype, or ``dtype``), copied there once: a copy to the
    GPU on every call would make the host wait for the GPU each time."""
    key = (id(constant), like.device, dtype or like.dtype)
    if key not in _COPIES:
        _COPIES[key] = constant.to(like.device, dtype or like.dtype)
    return _COPIES[key]


def constant(values, like: torch.Tensor) -> torch.Tensor:
    """Fixed numbers (a sequence, or nested sequences) as a tensor on ``like``'s device and dtype, made there once:
    a tensor built from a Python list is copied to the GPU on every call."""
    key = (_frozen(values), like.device, like.dtype)
    if key not in _COPIES:
        _COPIES[key] = torch.tensor(values, dtype=like.dtype, device=like.device)
    return _COPIES[key]


def _frozen(values):
    return tuple(map(_frozen, values)) if isinstance(values, (list, tuple)) else float(values)


def maybe_any(mask: torch.Tensor) -> bool:
    """``mask.any()`` on the CPU, where asking is free; True on the GPU without asking, which would make the host
    wait for the GPU, and in a compiled kernel (`asymdex_ms.kernels`), whose graph cannot depend on values. A branch
    it guards skips work on the CPU sim and always runs, as a ``torch.where``, on the GPU sim and when compiled."""
    return mask.is_cuda or torch.compiler.is_compiling() or bool(mask.any())


def quaternion_multiply(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    if torch.compiler.is_compiling():  # a compiler fuses products of elements, not a matrix product
        (aw, ax, ay, az), (bw, bx, by, bz) = a.unbind(-1), b.unbind(-1)
        return torch.stack(
            [
                aw * bw - ax * bx - ay * by - az * bz,
                aw * bx + ax * bw + ay * bz - az * by,
                aw * by - ax * bz + ay * bw + az * bx,
                aw * bz + ax * by - ay * bx + az * bw,
            ],
            -1,
        )
    left = (a @ on(_H, a).view(4, 16)).view(-1, 4, 4)  # sum_i a_i H[i]
    return (b.unsqueeze(1) @ left).squeeze(1)


def quaternion_invert(q: torch.Tensor) -> torch.Tensor:
    return q * on(_CONJ, q)


def quaternion_to_matrix(q: torch.Tensor) -> torch.Tensor:
    if torch.compiler.is_compiling():  # as in quaternion_multiply
        w, x, y, z = q.unbind(-1)
        R = [w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)]
        R += [2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)]
        R += [2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z]
        return torch.stack(R, -1).view(-1, 3, 3)
    return ((q.unsqueeze(2) * q.unsqueeze(1)).view(-1, 16) @ on(_C, q).view(16, 9)).view(-1, 3, 3)


def quaternion_apply(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    return matmul(quaternion_to_matrix(q), v.unsqueeze(-1)).squeeze(-1)


def matmul(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``a @ b`` for batches of small matrices; in a compiled kernel, as products and a sum that fuse with the ops
    around them (a matrix product is a library call of its own)."""
    if torch.compiler.is_compiling():
        return (a.unsqueeze(-1) * b.unsqueeze(-3)).sum(-2)
    return a @ b


def axis_angle_to_quaternion(w: torch.Tensor) -> torch.Tensor:
    angle = w.norm(dim=-1, keepdim=True)
    small = angle < 1e-6
    k = torch.where(small, 0.5 - angle**2 / 48, torch.sin(angle / 2) / torch.where(small, 1.0, angle))
    return torch.cat([torch.cos(angle / 2), w * k], dim=-1)


def axis_angle(q: torch.Tensor) -> torch.Tensor:
    """Quaternion -> rotation vector of the shortest rotation (angle in [0, pi])."""
    q = torch.where(q[..., :1] < 0, -q, q)
    s = q[..., 1:].norm(dim=-1, keepdim=True)
    angle = 2 * torch.atan2(s, q[..., :1])
    small = s < 1e-7
    return q[..., 1:] * torch.where(small, 2.0, angle / torch.where(small, 1.0, s))


def rotation_vector(R: torch.Tensor) -> torch.Tensor:
    """Rotation matrices (N, 3, 3) -> rotation vectors (N, 3), angle in [0, pi]."""
    v = (R - R.transpose(1, 2))[:, on(_SKEW_ROWS, R, torch.long), on(_SKEW_COLS, R, torch.long)] / 2  # sin(a) axis
    s = v.norm(dim=-1, keepdim=True)
    cos = ((R.diagonal(dim1=1, dim2=2).sum(-1, keepdim=True) - 1) / 2).clamp(-1, 1)
    angle = torch.atan2(s, cos)
    axis = v / s.clamp_min(1e-12)
    near_pi = cos < -0.9
    if maybe_any(near_pi):
        axis = torch.where(near_pi, _axis_near_pi(R, cos, v), axis)
    return torch.where((s < 1e-7) & (cos > 0), v, axis * angle)


def _axis_near_pi(R: torch.Tensor, cos: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Near pi, sin(a) -> 0 and v loses the axis: it is read from the symmetric part,
    (R + R^T)/2 = cos I + (1 - cos) a a^T, with the sign of v."""
    aaT = ((R + R.transpose(1, 2)) / 2 - cos.unsqueeze(-1) * on(_EYE3, R)) / (1 - cos).clamp_min(1e-6).unsqueeze(-1)
    k = aaT.diagonal(dim1=1, dim2=2).argmax(-1)
    col = aaT[torch.arange(R.shape[0], device=R.device), :, k]
    axis = col / col.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    return torch.where((axis * v).sum(-1, keepdim=True) < 0, -axis, axis)


def _left_jacobian_apply(w: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """V(w) v for the SO(3) left Jacobian V = I + a W + b W^2 (W = [w]x), which maps a twist's linear part to
    the translation of exp(twist). a = (1 - cos t) / t^2 is taken in its half-angle form, and b by its series
    below t = 0.3: the plain forms lose most of their digits to cancellation at small angles in float32."""
    theta = w.norm(dim=-1, keepdim=True)
    t = theta.clamp_min(1e-6)
    a = torch.where(theta < 1e-4, 0.5 - theta**2 / 24, 2 * (torch.sin(t / 2) / t) ** 2)
    b = torch.where(theta < 0.3, 1 / 6 - theta**2 / 120 + theta**4 / 5040, (t - torch.sin(t)) / t**3)
    wv = torch.linalg.cross(w, v)
    return v + a * wv + b * torch.linalg.cross(w, wv)


def _left_jacobian_solve(w: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
    """V(w)^-1 p in closed form: V^-1 = I - W/2 + c W^2 with c = 1/t^2 - cot(t/2) / (2t) for angles t in
    [0, pi], by its series below t = 0.3 (cancellation, as in `_left_jacobian_apply`)."""
    theta = w.norm(dim=-1, keepdim=True)
    t = theta.clamp_min(0.3)
    c = torch.where(theta < 0.3, 1 / 12 + theta**2 / 720 + theta**4 / 30240, 1 / t**2 - 0.5 / (t * torch.tan(t / 2)))
    wp = torch.linalg.cross(w, p)
    return p - 0.5 * wp + c * torch.linalg.cross(w, wp)


def pose_mul(p1, q1, p2, q2):
    """Compose T1 * T2."""
    return p1 + quaternion_apply(q1, p2), quaternion_multiply(q1, q2)


def pose_inv(p, q):
    qi = quaternion_invert(q)
    return -quaternion_apply(qi, p), qi


def log(p: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """SE(3) log: pose -> twist (v, w) of shape (N, 6) with exp(twist) == pose."""
    w = axis_angle(q)
    return torch.cat([_left_jacobian_solve(w, p), w], dim=-1)


def exp(twist: torch.Tensor):
    """SE(3) exp: twist (N, 6) -> pose (p, q)."""
    v, w = twist[:, :3], twist[:, 3:]
    return _left_jacobian_apply(w, v), axis_angle_to_quaternion(w)


def rotation_error(q_target: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """World-frame rotation vector that rotates ``q`` onto ``q_target``."""
    return axis_angle(quaternion_multiply(q_target, quaternion_invert(q)))
