# Seed Figures 6-7 and the demo's default mission: a rod pair around a cylindrical pillar.
name: rod_around_pillar
origin: {lat: 47.397742, lon: 8.545594, alt: 488.0}  # mission frame: NED metres from here
defaults:
  # 3 m/s and 35 deg of tilt: what a PX4 with default MPC_* limits and SIH drag tracks to < 1 m
  limits: {max_speed: 3.0, max_thrust_accel: 15.0, max_tilt_deg: 35}  # m/s, m/s^2 (specific thrust, > g), deg
planner:
  final_time: free
  nodes: 40
  scvx: {trust_region: 1.0, virtual_control_weight: auto, tolerance: 1.0e-4, max_iterations: 50}
vehicles:
  - name: alpha
    start: {position: [0, -1, -3], velocity: [0, 0, 0]}
    goal:  {position: [20, -1, -3], velocity: [0, 0, 0]}
  - name: bravo
    start: {position: [0, 1, -3], velocity: [0, 0, 0]}
    goal:  {position: [20, 1, -3], velocity: [0, 0, 0]}
links:
  - {between: [alpha, bravo], length: 2.0, max_slope_deg: 15}
obstacles:
  - {type: cylinder, center: [10, 0], radius: 1.5, margin: 0.3}
separation: 1.0
