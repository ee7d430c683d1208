"""``Kpam2Config``: the kpam2 peg-hole agent's settings (``policies.agents.kpam2_peg_hole``), by phase.

Units SI: m, m/s, N, N m, s, 1/s; angles in degrees where the name says ``_deg``. Directions: ``d`` is the
lowest-point direction in the nominal x-y plane, ``n`` is across the search lines. Why each default is
what it is (the trials and seeds behind it) is in ``docs/kpam2_peg_hole_tuning.md``.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Kpam2Config:
    rate_hz: float = 100.0  # agent ticks per second
    tilt_deg: float = 8.0  # tilt of the peg during the search, its lowest point towards d
    corner_direction_deg: float = 225.0  # d, in the nominal x-y plane
    # approach: above a spot outside the believed opening, on the +d side
    approach_height: float = 0.014  # m above the believed top where the first approach ends (then a slow touch)
    approach_tolerance: float = 0.0003  # m from its target where an approach ends
    reapproach_height: float = 0.003  # m above the last touch where later approaches end
    approach_gain: float = 8.0  # 1/s, position gain of the approaches (free space above the fixture)
    approach_rotation_gain: float = 6.0  # 1/s, rotation gain of the approaches' turns (to upright and back)
    approach_max_speed: float = 0.06  # m/s, approaches only; every phase that can touch keeps to max_speed
    touch_distance: float = 0.06  # m from the believed centre, on the +d side, where the search begins
    expected_error: float = 0.012  # m: how far past the believed centre a slide goes before it counts as a miss
    pass_spacing: float = 0.003  # m between parallel search lines
    max_passes: int = 9  # search lines before giving up
    # touch: guarded descent
    touch_speed: float = 0.008  # m/s
    touch_slow_speed: float = 0.003  # m/s near the surface
    slow_above: float = 0.0015  # m above the height of the last touch where the slow descent begins
    touch_force: float = 2.0  # N of filtered contact force that ends the descent
    press_force: float = 3.0  # N, normal force while searching
    # slide: drag along -d through the believed centre, watching for the dip
    slide_speed: float = 0.01  # m/s
    stall_force: float = 3.5  # N of lateral resistance: the slide is caught on something
    dip_depth: float = 0.0001  # m: a drop this deep within dip_window means the lowest point is in the opening
    dip_window: float = 0.3  # s: the drop is taken against this window's highest point (a slow drift is no dip)
    catch_rise: float = 0.0005  # m above the surface: the dragged lowest point caught in the opening (tipped up)
    hop_height: float = 0.0006  # m: lift over a bump in the surface
    hop_length: float = 0.0015  # m
    # lock: push back along +d into the hole's corner
    lock_force: float = 5.0  # N into the hole's corner
    lock_down_force: float = 0.3  # N: just enough to keep the lowest point below the rim
    lock_time: float = 0.3  # s the keypoint must stay within lock_still_distance to count as settled
    lock_still_distance: float = 0.0002  # m
    lock_force_tolerance: float = 1.0  # N between the wanted and the measured corner force, sideways
    lock_max_time: float = 4.0  # s
    lock_max_travel: float = 0.005  # m: pushed this far with no descent, the dip was not the hole
    lock_min_descent: float = 0.0005  # m below the touched surface that a lowest point caught in the opening reaches
    lock_wall_turn: float = 0.001  # m across the line that a slid-off lock moved: a round wall turned it, search there
    climb_rise: float = 0.0003  # m: a lowest point pushed into the corner that rises this much rides up a chamfer
    chamfer_push: float = 3.0  # N, sideways and down each (45 degrees), on a chamfer
    # sink and center: a dip pressed straight down, and stepped across the line while it deepens
    sink_time: float = 0.3  # s pressed straight down after a dip, so the lowest point sinks below the rim
    center_below: float = 0.0004  # m below the surface before the dip: shallower after the sink, step across
    center_step: float = 0.001  # m across the line per step
    center_force_min: float = 0.1  # N: the first step goes the way the contact pushed the peg, if this hard (else +n)
    center_dwell: float = 0.3  # s pressed at each step before its depth is read
    center_gain: float = 0.00003  # m deeper than the best so far that counts as towards the middle
    center_max_steps: int = 6
    center_reach: float = 0.0001  # m from a step's target where it counts as reached
    center_step_time: float = 1.0  # s: a step friction keeps short of its target is read where it stopped
    # straighten: upright about the contact point, still pushing into the corner
    straighten_rate_deg: float = 4.0  # deg/s
    straighten_max_descent: float = 0.001  # m/s, the most the push into the corner descends while straightening
    straighten_extra_time: float = 2.0  # s past upright that the rotation may take to settle before inserting
    # lost support, in every press
    catch_fraction: float = 0.3  # of the pressing force: a reading below it, with the filtered force above, is a lost support
    overrun_factor: float = 1.5  # the keypoint falling this many times faster than a press may descend is a lost support
    overrun_window: float = 0.05  # s over which that speed is measured
    push_speed: float = 0.004  # m/s, the most the corner push moves: the peg meets the wall no faster
    # insert: down under compliance
    insert_force: float = 6.0  # N
    insert_speed: float = 0.003  # m/s, the most the insertion descends where the play is narrow or unknown
    # probe: the lateral play of the bore, measured against both walls, sets the insertion's speed
    probe_depth: float = 0.005  # m below where the insertion began (past any chamfer) where the play is probed
    probe_force: float = 1.5  # N against each wall (force control: the joint servo is soft sideways)
    probe_admittance: float = 0.01  # m/s per N
    probe_speed: float = 0.005  # m/s, the most it moves sideways
    probe_force_tolerance: float = 0.3  # N: settled against a wall
    probe_dwell: float = 0.1  # s settled while the wall's position is read
    probe_max_travel: float = 0.0005  # m each way, or probe_max_time: no wall, no reading (insert at insert_speed)
    probe_max_time: float = 1.5  # s each way
    play_slow: float = 0.00008  # m: this much play or less, insert_speed
    play_fast: float = 0.00015  # m: this much or more, insert_fast_speed; linear between
    insert_fast_speed: float = 0.008  # m/s
    insert_fast_max_force: float = 4.0  # N: a reading over this while inserting fast drops back to insert_speed for good
    insert_tilt_deg: float = 0.9  # deg a peg may stand off the axis: deeper than play / tan(it), insert_deep_speed
    insert_deep_speed: float = 0.005  # m/s
    insert_deep_ramp: float = 0.001  # m over which the insertion slows down to insert_deep_speed
    wall_backoff: float = 0.00002  # m the peg moves back from the hole's corner before it pushes in
    insert_lateral_admittance: float = 0.004  # m/s per N sideways while inserting
    insert_max_lateral_speed: float = 0.002  # m/s, the most the insertion moves sideways in the bore
    insert_max_rot_speed: float = 0.05  # rad/s, the most it turns in the bore
    insert_anchor_follow_time: float = 1.0  # s: the lateral anchor of the insertion follows the peg this slowly
    rot_compliance: float = 0.15  # rad per N m of contact torque, in contact with the hole
    insert_align_rate: float = 0.5  # rad/s per N m: the insertion's held yaw turns with the contact's yaw torque
    insert_align_max_deg: float = 1.0  # the most it turns from where the insertion began
    wall_align_rate: float = 2.0  # rad/s per N m: the yaw's turn against the walls (lock, straighten), to the same limit
    insert_dither: float = 0.0001  # m: radius of the small circle the lateral anchor runs while inserting
    insert_dither_hz: float = 2.0
    # stuck on the rim: the same line again, once, from just outside, before the next line
    retry_back: float = 0.003  # m outside where the stuck peg stands that the retried line starts
    stuck_time: float = 3.0  # s: an insertion not stuck_descent further down by then stands on the rim
    stuck_time_no_chamfer: float = 1.5  # s, the same where the lock felt no chamfer
    stuck_descent: float = 0.001  # m
    lift_out: float = 0.004  # m above the last touch: the insertion has lost the hole, search the next line
    # in shadow of another driver (DAgger's labels): an approach ends where the robot goes down or touches
    # near its target, not only once it stands within approach_tolerance of it (a learner rarely does), so
    # the phases after it run on what the robot does
    follow: bool = False
    follow_reach: float = 0.005  # m from the approach's target, across the surface, where a descent counts as its end
    # the compliance and the servo of every phase
    admittance: float = 0.004  # m/s per N of force error
    position_gain: float = 4.0  # 1/s
    rotation_gain: float = 3.0  # 1/s
    max_speed: float = 0.03  # m/s
    max_rot_speed: float = 0.5  # rad/s
    filter_time: float = 0.03  # s, low-pass on the wrench before any threshold
    # measure: where the contact is, from the wrench at the keypoint
    measure_time: float = 0.8  # s pressed while the contact's position is averaged (wrist force noise)
    measure_force: float = 5.0  # N pressed while measuring where the contact is
    # flush: the end pressed on the top, upright as perceived, its tilt yielding until it lies flat
    flush_rate: float = 1.5  # rad/s per N m of tilt torque (an end on its edge reads F x half its width)
    flush_max_rot_speed: float = 0.1  # rad/s
    flush_time: float = 0.8  # s pressed
    flush_average_time: float = 0.4  # s at its end over which the flat pose is averaged
    flush_max_deg: float = 5.0  # the most "upright" may differ from the perceived axis
    # the periodic switch between closed-loop and feed-forward motion (Tang et al. 2015)
    switch_period: float = 0.5  # s: closed-loop, then feed-forward for feedforward_time
    feedforward_time: float = 0.1  # s
    feedforward_speed: float = 0.004  # m/s down: the push that frees a peg standing on the bore's edge
