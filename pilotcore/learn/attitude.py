"""The attitude a body-rate reference leads to, and how far an aircraft is from it, for N aircraft at once.

A pilot demonstration's P, Q, R integrated from an aircraft's own starting attitude give the attitude the
aircraft would have if it tracked the rates exactly: the demonstration's bank, pitch and heading change
carried over to that start. The attitude is a direction-cosine matrix, integrated exactly over each step of
constant rates, so it has none of the Euler angles' singularity at the vertical (the Split-S pull-through).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


def wrap(angle: FloatArray) -> FloatArray:
    """Angles wrapped to [-pi, pi), rad."""
    return np.asarray((np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi)


def body_to_earth(phi: FloatArray, theta: FloatArray, psi: FloatArray) -> FloatArray:
    """(N, 3, 3) rotation from body to earth axes of the Euler angles (rad): Rz(psi) Ry(theta) Rx(phi)."""
    cf, sf, ct, st, cp, sp = np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta), np.cos(psi), np.sin(psi)
    return np.stack([
        np.stack([ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp], axis=-1),
        np.stack([ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp], axis=-1),
        np.stack([-st, sf * ct, cf * ct], axis=-1)], axis=-2)


def rotation(omega: FloatArray, dt_s: float) -> FloatArray:
    """(N, 3, 3) body-axis rotation over ``dt_s`` at constant body rates ``omega`` (N, 3) rad/s (Rodrigues)."""
    angle_vector = np.asarray(omega, dtype=np.float64) * dt_s
    angle = np.linalg.norm(angle_vector, axis=-1)
    small = angle < 1e-9
    safe = np.where(small, 1.0, angle)
    a = np.where(small, 1.0 - angle**2 / 6.0, np.sin(angle) / safe)
    b = np.where(small, 0.5 - angle**2 / 24.0, (1.0 - np.cos(angle)) / safe**2)
    x, y, z = angle_vector[..., 0], angle_vector[..., 1], angle_vector[..., 2]
    zero = np.zeros_like(x)
    skew = np.stack([np.stack([zero, -z, y], -1), np.stack([z, zero, -x], -1), np.stack([-y, x, zero], -1)], -2)
    return np.asarray(np.eye(3) + a[..., None, None] * skew + b[..., None, None] * (skew @ skew))


def rotation_vector(matrix: FloatArray) -> FloatArray:
    """(N, 3) axis times angle (rad) of the rotations ``matrix`` (N, 3, 3), the angle in [0, pi]."""
    cos = np.clip((np.trace(matrix, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    angle = np.arccos(cos)
    vee = np.stack([matrix[..., 2, 1] - matrix[..., 1, 2], matrix[..., 0, 2] - matrix[..., 2, 0],
                    matrix[..., 1, 0] - matrix[..., 0, 1]], axis=-1)
    sin = np.sin(angle)
    scale = np.where(sin > 1e-6, angle / (2.0 * np.maximum(sin, 1e-6)), 0.5)
    out = np.asarray(vee * scale[..., None])
    for i in np.flatnonzero(angle > np.pi - 1e-3):  # near half a turn the skew part vanishes: the axis from R + I
        outer = (matrix[i] + np.eye(3)) / 2.0  # = axis axis^T at pi
        k = int(np.argmax(np.diag(outer)))
        axis = outer[:, k] / np.sqrt(max(outer[k, k], 1e-12))
        axis /= np.linalg.norm(axis)
        sign = 1.0 if float(axis @ vee[i]) >= 0.0 else -1.0
        out[i] = sign * axis * angle[i]
    return out


class IdealAttitude:
    """Per aircraft, the attitude its reference rates lead to from its own start, and its heading unwrapped.

    :meth:`start` sets rows to an aircraft's attitude, :meth:`advance` integrates one step of reference rates,
    :meth:`errors` gives the rotation from the aircraft's attitude to the ideal one (body axes, rad) and the
    heading still to turn (ideal heading minus the aircraft's, both unwrapped from the start, rad)."""

    def __init__(self, n: int) -> None:
        self.matrix = np.tile(np.eye(3), (n, 1, 1))
        self.psi = np.zeros(n)

    def start(self, phi: FloatArray, theta: FloatArray, psi: FloatArray, rows: Any = slice(None)) -> None:
        """Rows ``rows`` start at the Euler angles given (rad; ``psi`` unwrapped as the aircraft reports it)."""
        self.matrix[rows] = body_to_earth(np.asarray(phi), np.asarray(theta), np.asarray(psi))
        self.psi[rows] = psi

    def advance(self, omega_ref: FloatArray, dt_s: float) -> None:
        """One step of ``dt_s`` at the reference rates ``omega_ref`` (N, 3), rad/s."""
        same = len(omega_ref) > 1 and bool(np.all(omega_ref == omega_ref[:1]))  # one reference for every row
        self.matrix = self.matrix @ rotation(omega_ref[:1] if same else omega_ref, dt_s)
        heading = np.arctan2(self.matrix[:, 1, 0], self.matrix[:, 0, 0])
        self.psi = self.psi + wrap(heading - self.psi)

    def errors(self, phi: FloatArray, theta: FloatArray, psi: FloatArray) -> tuple[FloatArray, FloatArray]:
        """(N, 3) rotation vector from the aircraft's attitude to the ideal one in body axes, rad, and (N,) the
        ideal heading minus the aircraft's (unwrapped), rad."""
        actual = body_to_earth(np.asarray(phi), np.asarray(theta), np.asarray(psi))
        return rotation_vector(np.swapaxes(actual, -1, -2) @ self.matrix), self.psi - np.asarray(psi)
