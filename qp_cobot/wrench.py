"""Wrench pipeline: bias → gravity compensation (3.5)–(3.6) → low-pass (4.1) → deadband.

Input: the raw reading (f_sensor, tau_sensor), the wrench the tool exerts on the sensor
in the sensor frame. Output: the wrench the operator (or the environment) applies to the
tool, in the world frame, torque about the sensor origin:

    f_world_h   = R_world_sensor (f_sensor − f_offset) − m g_world                  (3.5)
    tau_world_h = R_world_sensor (tau_sensor − tau_offset) − r_world × (m g_world)  (3.6)

with r_world = R_world_sensor c_sensor the tool's centre of mass seen from the sensor
origin and g_world = [0, 0, −9.81] m/s². (The seed writes the moment term with the
opposite sign in its definition of τ_g; this is the physically consistent form: at rest
the sensor carries exactly the tool's weight and its moment r × m g.)

Low-pass (4.1): F_low,k = F_low,k−1 + K_f (F_raw,k − F_low,k−1) δt, with K_f [1/s].
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .backends.base import WrenchSample
from .config import ToolConfig

G_WORLD = np.array([0.0, 0.0, -9.81])   # [m/s²]


class SensorFault(RuntimeError):
    """The F/T reading cannot be trusted (NaN, frozen, spike, dropout)."""


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a × b for 3-vectors (np.cross costs ~20 µs per call; this ~1 µs)."""
    a0, a1, a2 = a.tolist()
    b0, b1, b2 = b.tolist()
    return np.array((a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0))


def deadband(x: np.ndarray, threshold: np.ndarray) -> np.ndarray:
    """Per-axis deadband: 0 inside ±threshold, shifted towards 0 outside (continuous)."""
    return np.sign(x) * np.maximum(np.abs(x) - threshold, 0.0)


@dataclass
class WrenchState:
    t: float = 0.0
    f_world: np.ndarray = field(default_factory=lambda: np.zeros(3))        # [N] compensated
    tau_world: np.ndarray = field(default_factory=lambda: np.zeros(3))      # [N·m] about sensor
    f_world_low: np.ndarray = field(default_factory=lambda: np.zeros(3))    # [N] low-passed
    tau_world_low: np.ndarray = field(default_factory=lambda: np.zeros(3))  # [N·m] low-passed
    raw: np.ndarray = field(default_factory=lambda: np.zeros(6))            # [N, N·m] sensor
    seq: int = -1

    @property
    def wrench_world(self) -> np.ndarray:
        return np.concatenate((self.f_world, self.tau_world))


class WrenchPipeline:
    """Compensates and filters the sensor's wrench every control cycle."""

    def __init__(self, tool: ToolConfig, lowpass_gain: float = 20.0):
        self.tool = tool
        self.lowpass_gain = lowpass_gain         # K_f [1/s] of (4.1)
        self._mg_world = tool.mass * G_WORLD     # [N] the tool's weight, world
        self.state = WrenchState()
        self._started = False

    def set_tool(self, tool: ToolConfig) -> None:
        self.tool = tool
        self._mg_world = tool.mass * G_WORLD

    def gravity_wrench_sensor(self, R_world_sensor: np.ndarray) -> np.ndarray:
        """The tool's weight and moment as the sensor sees them at rest (sensor frame)."""
        mg_sensor = R_world_sensor.T @ self._mg_world
        return np.concatenate((mg_sensor, cross(self.tool.com_in_sensor, mg_sensor)))

    def process(self, sample: WrenchSample, R_world_sensor: np.ndarray, dt: float) -> WrenchState:
        f_s = sample.force
        tau_s = sample.torque
        if not (np.isfinite(f_s).all() and np.isfinite(tau_s).all()):
            raise SensorFault(f"F/T sample {sample.seq} at t={sample.t:.4f} s contains NaN/inf")
        st = self.state
        f_w = R_world_sensor @ (f_s - self.tool.force_offset) - self._mg_world
        r_world = R_world_sensor @ self.tool.com_in_sensor
        tau_w = (R_world_sensor @ (tau_s - self.tool.torque_offset)
                 - cross(r_world, self._mg_world))
        if not self._started:
            st.f_world_low = f_w.copy()
            st.tau_world_low = tau_w.copy()
            self._started = True
        else:
            k = min(self.lowpass_gain * dt, 1.0)
            st.f_world_low = st.f_world_low + k * (f_w - st.f_world_low)
            st.tau_world_low = st.tau_world_low + k * (tau_w - st.tau_world_low)
        st.t = sample.t
        st.f_world = f_w
        st.tau_world = tau_w
        st.raw = np.concatenate((f_s, tau_s))
        st.seq = sample.seq
        return st
