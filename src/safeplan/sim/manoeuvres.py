"""Scripted CV manoeuvres that make the emergencies.

- Hard braking: from ``brake_time_s`` the vehicle brakes at ``brake_decel_mps2``
  until its speed falls to ``brake_to_speed_mps`` (0: a stop); that speed becomes
  its desired speed, which car following then keeps. With
  ``brake_after_lane_change`` the braking starts when the vehicle's lane change
  ends (a cut-in followed by braking).
- Lane change: from y ``lc_from_y_m`` to ``lc_to_y_m`` over ``lc_duration_s`` with the
  smooth profile ``(1 - cos(pi tau)) / 2`` (tau: elapsed fraction). It starts
  when the bumper-to-bumper x gap to vehicle ``lc_trigger_ref`` falls to
  ``lc_trigger_gap_m`` (a cut-in in front of an AV, or a swerve around a stopped car)
  or at ``lc_latest_s``, whichever comes first. A vehicle with ``cruise`` set holds
  its desired speed, ignoring its leader, until its lane change ends.
- A stopped vehicle is a CV with speed 0 and desired speed 0.

Crashed vehicles follow no script. A lane change pauses (its start moves later by
the sub-step) while the car is slower than ``LC_MIN_SPEED_MPS``: a car nearly at rest
cannot make a motion along the road (its heading would turn toward 90 degrees).

These rules run inside the compiled sub-step, :func:`safeplan.sim.motion_kernels.
trigger_lane_changes` and :func:`safeplan.sim.motion_kernels.substep`.
"""

LC_MIN_SPEED_MPS = 3.0  # a lane change pauses while the car is slower than this
