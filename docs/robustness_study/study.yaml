name: robustness
description: '1000 runs: random start/goal, every fault set, fault at 10-80 % of the
  way, bank diagnosis'
base: scenario1
seed: 2026
samples: 1000
duration_s: 60.0
timeout_s: 600.0
stop_at_rest_s: 2.0
stop_at_stall_s: 5.0
start:
  x:
    uniform: [-2.0, 2.0]
  y:
    uniform: [-2.0, 2.0]
  theta:
    uniform: [-3.14159, 3.14159]
goal:
  x:
    uniform: [-2.0, 2.0]
  y:
    uniform: [-2.0, 2.0]
  theta:
    uniform: [-3.14159, 3.14159]
min_start_goal_distance_m: 1.0
max_tries: 200
faults:
  sets:
  - []
  - [1]
  - [2]
  - [3]
  - [4]
  - [1, 2]
  - [1, 3]
  - [1, 4]
  - [2, 3]
  - [2, 4]
  - [3, 4]
  kinds: [loss]
  progress:
    uniform: [0.1, 0.8]
  effectiveness:
    fixed: 0.5
diagnosis: [bank]
camera: [false]
robot: {}
