# Four quadcopters trade opposite corners through one shared area, all at once (the seed's
# introduction: simultaneous flight through the same area instead of a serial assembly line).
name: swap4
origin: {lat: 47.397742, lon: 8.545594, alt: 488.0}
defaults:
  limits: {max_speed: 3.0, max_thrust_accel: 14.0, max_tilt_deg: 35}  # flyable by a default-parameter PX4
planner: {final_time: free, nodes: 40}
vehicles:
  - name: v1
    start: {position: [0, 0, -4]}
    goal:  {position: [10, 10, -4]}
  - name: v2
    start: {position: [10, 10, -4]}
    goal:  {position: [0, 0, -4]}
  - name: v3
    start: {position: [0, 10, -4]}
    goal:  {position: [10, 0, -4]}
  - name: v4
    start: {position: [10, 0, -4]}
    goal:  {position: [0, 10, -4]}
separation: 1.5
