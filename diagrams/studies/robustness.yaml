# Robustness of the fault-tolerant loop: random feasible start and goal in
# the thesis's workspace (scenario 1's wall and obstacles), every fault set
# including none, each fault striking while the robot moves (once it has
# covered a share uniform in 0.1-0.8 of its start-to-goal distance), and the
# hypothesis bank diagnosing in the loop (no oracle). Each run ends 2 s after
# the robot comes to rest at its goal (stop_at_rest_s) or 5 s after it stalls
# away from it (stop_at_stall_s), the studies' defaults.
name: robustness
description: "1000 runs: random start/goal, every fault set, fault at 10-80 % of the way, bank diagnosis"
base: scenario1
seed: 2026
samples: 1000
duration_s: 60.0
timeout_s: 600.0
start:
  x: {uniform: [-2.0, 2.0]}
  y: {uniform: [-2.0, 2.0]}
  theta: {uniform: [-3.14159, 3.14159]}
goal:
  x: {uniform: [-2.0, 2.0]}
  y: {uniform: [-2.0, 2.0]}
  theta: {uniform: [-3.14159, 3.14159]}
min_start_goal_distance_m: 1.0
max_tries: 200
faults:
  sets: [[], [1], [2], [3], [4], [1, 2], [1, 3], [1, 4], [2, 3], [2, 4], [3, 4]]
  progress: {uniform: [0.1, 0.8]}
diagnosis: [bank]
camera: [false]
