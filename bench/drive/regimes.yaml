# The operating regimes of the bench (bench/drive/regime.py; bench/drive/README.md says why these
# numbers). A regime is what training data and runs are made under: the expert's speeds, the ECU's
# limits, the tyres' grip, the Turn Distance, the speed label and the data's entry interface.
# `python -m bench record --regime NAME`, `python -m bench run --regime NAME`; a file of this form
# with one regime is a regime too (`--regime my_regime.yaml`).

robust:
  description: >-
    the bench's data so far: turn networks trained on entries from 0.6 to 2.0 m/s with heading and
    offset spread and noise, so their entry interface is wide and forgives a fast entry
  cruise_speed: 2.0        # m/s, Follow Lane
  turn_speed: 1.0          # m/s, turns and Transition (the paper's Transition speed)
  cross_speed: 1.5         # m/s, through junctions
  ecu_max_accel: 2.0       # m/s^2, the ECU's limit on the rise of the wheel-speed target
  ecu_max_decel: 3.0       # m/s^2, its braking limit
  ecu_max_steer_rate: 6.0  # rad/s, its steering-rate limit
  grip: 0.6                # tyre friction coefficient of the plant
  turn_distance: 0.6       # m before a turn or crossing where its window (and its data) begins
  speed_label: followable  # the target speed clipped to what the car can follow within label_horizon_s
  label_horizon_s: 0.2     # s
  entry:
    follow_lane:    {speed: [0.0, 2.2], heading_deg: 10.0, offset_m: 0.05, noise: true}
    turn_left:      {speed: [0.6, 2.0], heading_deg: 10.0, offset_m: 0.05, noise: true}
    turn_right:     {speed: [0.6, 2.0], heading_deg: 10.0, offset_m: 0.05, noise: true}
    cross_crossing: {speed: [0.6, 2.0], heading_deg: 10.0, offset_m: 0.05, noise: true}

paper:
  description: >-
    the paper's conditions: Follow Lane at the maximum safe speed, turn and crossing networks
    trained only on the entries a careful driver gives them (aligned with the lane, at turn or
    crossing speed, no noise), so their entry interface is narrow
  cruise_speed: 2.3        # m/s: the grip limit sqrt(mu g R) of a 1.0 m bend (turn_max_radius), less a margin
  turn_speed: 1.0
  cross_speed: 1.5
  ecu_max_accel: 2.0
  ecu_max_decel: 3.0
  ecu_max_steer_rate: 6.0
  grip: 0.6
  turn_distance: 0.6
  speed_label: followable
  label_horizon_s: 0.2
  entry:
    follow_lane:    {speed: [0.0, 2.5], heading_deg: 10.0, offset_m: 0.05, noise: true}
    turn_left:      {speed: [0.95, 1.05], heading_deg: 0.0, offset_m: 0.0, noise: false}
    turn_right:     {speed: [0.95, 1.05], heading_deg: 0.0, offset_m: 0.0, noise: false}
    cross_crossing: {speed: [1.45, 1.55], heading_deg: 0.0, offset_m: 0.0, noise: false}
