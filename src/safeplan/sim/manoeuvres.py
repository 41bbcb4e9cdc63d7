"""Scripted CV manoeuvres that make the emergencies.

- Hard braking: from ``brake_time_s`` the vehicle brakes at ``brake_decel_mps2``
  until its speed falls to ``brake_to_speed_mps`` (0: a stop); that speed becomes
  its desired speed, which car following then keeps. With
  ``brake_after_lane_change`` the braking starts when the vehicle's lane change
  ends (a cut-in followed by braking).
- Lane change: from y ``lc_from_y_m`` to ``lc_to_y_m`` over ``lc_duration_s`` with the
  smooth profile of :func:`safeplan.sim.dynamics.lane_change_fraction`. It starts
  when the bumper-to-bumper x gap to vehicle ``lc_trigger_ref`` falls to
  ``lc_trigger_gap_m`` (a cut-in in front of an AV, or a swerve around a stopped car)
  or at ``lc_latest_s``, whichever comes first. A vehicle with ``cruise`` set holds
  its desired speed, ignoring its leader, until its lane change ends.
- A stopped vehicle is a CV with speed 0 and desired speed 0.

Crashed vehicles follow no script. Scripts touch few vehicles, so the functions
here work on the compacted set of scripted vehicles.
"""

from __future__ import annotations

import numpy as np

from safeplan.sim.dynamics import lane_change_fraction
from safeplan.sim.state import NEVER_S, NO_VEHICLE, SimState


def trigger_lane_changes(state: SimState, time_s: np.ndarray) -> None:
    """Start the lane changes whose trigger fired by ``time_s`` (E,)."""
    waiting = state.lc_has_script & (state.lc_start_s >= NEVER_S) & ~state.crashed & state.present
    flat = np.flatnonzero(waiting)
    if flat.size == 0:
        return
    num_vehicles = state.num_vehicles
    env = flat // num_vehicles
    ref = state.lc_trigger_ref.ravel()[flat]
    has_ref = ref != NO_VEHICLE
    ref_flat = env * num_vehicles + np.where(has_ref, ref, 0)
    x, length = state.x_m.ravel(), state.length_m.ravel()
    gap = np.abs(x[ref_flat] - x[flat]) - 0.5 * (length[ref_flat] + length[flat])
    t = time_s[env]
    fire = (has_ref & (gap <= state.lc_trigger_gap_m.ravel()[flat])) | (
        t >= state.lc_latest_s.ravel()[flat]
    )
    np.put(state.lc_start_s, flat[fire], t[fire])


LC_MIN_SPEED_MPS = 3.0  # a lane change pauses while the car is slower than this


def lane_changing(state: SimState, time_s: np.ndarray, margin_s: float) -> np.ndarray:
    """Flat indices of CVs whose lane change is under way at ``time_s`` or ended less
    than ``margin_s`` ago (so the final position is written once)."""
    started = state.lc_has_script & (state.lc_start_s < NEVER_S) & ~state.crashed & state.present
    flat = np.flatnonzero(started)
    if flat.size == 0:
        return flat
    env = flat // state.num_vehicles
    end = state.lc_start_s.ravel()[flat] + state.lc_duration_s.ravel()[flat]
    return flat[time_s[env] < end + margin_s]


def lane_change_lateral(state: SimState, flat: np.ndarray, time_s: np.ndarray):
    """(y, lateral speed, lateral accel) at ``time_s`` of the vehicles at flat indices."""
    env = flat // state.num_vehicles
    duration = state.lc_duration_s.ravel()[flat]
    tau = np.clip((time_s[env] - state.lc_start_s.ravel()[flat]) / duration, 0.0, 1.0)
    frac, dfrac = lane_change_fraction(tau)
    start_y = state.lc_from_y_m.ravel()[flat]
    span = state.lc_to_y_m.ravel()[flat] - start_y
    active = tau < 1.0
    vy = np.where(active, span * dfrac / duration, 0.0)
    # d2s/dtau2 of (1 - cos(pi tau)) / 2 is (pi^2 / 2) cos(pi tau)
    ay = np.where(active, span * 0.5 * np.pi**2 * np.cos(np.pi * tau) / duration**2, 0.0)
    return start_y + span * frac, vy, ay


def pause_slow_lane_changes(state: SimState, flat: np.ndarray, dt_s: float) -> np.ndarray:
    """A lane change is a motion along the road; a car nearly at rest cannot make it
    (its heading would turn toward 90 degrees). Hold those by moving their start later
    by the sub-step; returns the mask of ``flat`` that keeps moving."""
    slow = state.vx_mps.ravel()[flat] < LC_MIN_SPEED_MPS
    if slow.any():
        held = flat[slow]
        np.put(state.lc_start_s, held, state.lc_start_s.ravel()[held] + dt_s)
    return ~slow


def finish_lane_changes(state: SimState, time_s: np.ndarray) -> None:
    """After a lane change ends: start the braking of cut-ins, and a swerving leader
    returns to car following."""
    if not state.lc_has_script.any():
        return
    t = time_s[:, None]
    ended = state.lc_has_script & (t >= state.lc_start_s + state.lc_duration_s)
    state.cruise &= ~ended
    start_brake = ended & state.brake_after_lane_change & (state.brake_time_s >= NEVER_S)
    if start_brake.any():
        state.brake_time_s = np.where(start_brake, t, state.brake_time_s)


def apply_braking(state: SimState, accel: np.ndarray, time_s: np.ndarray, dt_s: float) -> None:
    """Override ``accel`` (E, V) in place where scripted braking applies this sub-step.

    Once braking is due, the target speed becomes the vehicle's desired speed, so
    that car following keeps it after the braking ends."""
    due = (time_s[:, None] >= state.brake_time_s) & ~state.crashed & state.present
    if not due.any():
        state.braking[:] = False
        return
    active = due & (state.speed_mps > state.brake_to_speed_mps + 1e-9)
    np.minimum(
        state.desired_speed_mps, state.brake_to_speed_mps, out=state.desired_speed_mps, where=due
    )
    state.braking = active
    # do not brake below the target within the sub-step
    scripted = np.maximum(
        -state.brake_decel_mps2, (state.brake_to_speed_mps - state.speed_mps) / dt_s
    )
    np.copyto(accel, scripted, where=active)
