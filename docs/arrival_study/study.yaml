name: arrival
description: '700 fault-free runs: random start and goal over the free space, 7 obstacle
  layouts of 2-5 obstacles'
base: scenario1
seed: 2027
samples: 700
duration_s: 60.0
timeout_s: 600.0
stop_at_rest_s: 2.0
stop_at_stall_s: 5.0
start:
  x:
    uniform: [-2.15, 2.15]
  y:
    uniform: [-2.15, 2.15]
  theta:
    uniform: [-3.14159, 3.14159]
goal:
  x:
    uniform: [-2.15, 2.15]
  y:
    uniform: [-2.15, 2.15]
  theta:
    uniform: [-3.14159, 3.14159]
min_start_goal_distance_m: 1.0
max_tries: 200
obstacle_layouts:
- - center: [-0.6, 1.2]
    radius: 0.1
  - center: [0.4, 0.1]
    radius: 0.2
- - center: [0.0, 1.0]
    radius: 0.25
  - center: [-0.866, -0.5]
    radius: 0.25
  - center: [0.866, -0.5]
    radius: 0.25
- - center: [0.9, 0.9]
    radius: 0.2
  - center: [-0.9, 0.9]
    radius: 0.2
  - center: [-0.9, -0.9]
    radius: 0.2
  - center: [0.9, -0.9]
    radius: 0.2
- - center: [0.0, 0.0]
    radius: 0.3
  - center: [0.99, 0.99]
    radius: 0.15
  - center: [-0.99, 0.99]
    radius: 0.15
  - center: [-0.99, -0.99]
    radius: 0.15
  - center: [0.99, -0.99]
    radius: 0.15
- - center: [0.5, 0.3]
    radius: 0.6
  - center: [-1.2, -0.9]
    radius: 0.25
- - center: [-1.3, 0.1]
    radius: 0.15
  - center: [-0.2, 0.2]
    radius: 0.2
  - center: [0.9, -0.1]
    radius: 0.2
  - center: [0.1, -1.3]
    radius: 0.2
- - center: [-0.65, 0.6]
    radius: 0.3
  - center: [0.7, 0.6]
    radius: 0.3
  - center: [0.0, -1.0]
    radius: 0.35
faults:
  sets:
  - []
  kinds: [loss]
  effectiveness:
    fixed: 0.5
diagnosis: [oracle]
camera: [false]
robot: {}
