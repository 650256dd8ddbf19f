# Arrive from anywhere: the fault-free robot from a random start to a random
# goal, both drawn over the free space (anywhere the robot's disc is clear
# of the wall and the obstacles), in seven obstacle layouts of 2-5
# obstacles, each admissible (inflated by the robot radius 0.35 m, the
# obstacles keep clear of each other and of the wall: every passage is
# wider than the robot; load_study checks each). Each run ends 2 s after the
# robot comes to rest at its goal, or after 60 s. The report's
# study_failures.png maps, per layout, where the runs that did not arrive
# started, aimed and ended.
name: arrival
description: "700 fault-free runs: random start and goal over the free space, 7 obstacle layouts of 2-5 obstacles"
base: scenario1
seed: 2027
samples: 700
duration_s: 60.0
timeout_s: 600.0
stop_at_rest_s: 2.0
# The inflated wall (radius 2.5 - 0.35 m) fits in this square; draws
# outside the free space are drawn again.
start:
  x: {uniform: [-2.15, 2.15]}
  y: {uniform: [-2.15, 2.15]}
  theta: {uniform: [-3.14159, 3.14159]}
goal:
  x: {uniform: [-2.15, 2.15]}
  y: {uniform: [-2.15, 2.15]}
  theta: {uniform: [-3.14159, 3.14159]}
min_start_goal_distance_m: 1.0
max_tries: 200
obstacle_layouts:
  # 0: the thesis's two obstacles (scenario 1).
  - - {center: [-0.6, 1.2], radius: 0.1}
    - {center: [0.4, 0.1], radius: 0.2}
  # 1: a triangle around the centre.
  - - {center: [0.0, 1.0], radius: 0.25}
    - {center: [-0.866, -0.5], radius: 0.25}
    - {center: [0.866, -0.5], radius: 0.25}
  # 2: a square of four.
  - - {center: [0.9, 0.9], radius: 0.2}
    - {center: [-0.9, 0.9], radius: 0.2}
    - {center: [-0.9, -0.9], radius: 0.2}
    - {center: [0.9, -0.9], radius: 0.2}
  # 3: one in the centre, four around it.
  - - {center: [0.0, 0.0], radius: 0.3}
    - {center: [0.99, 0.99], radius: 0.15}
    - {center: [-0.99, 0.99], radius: 0.15}
    - {center: [-0.99, -0.99], radius: 0.15}
    - {center: [0.99, -0.99], radius: 0.15}
  # 4: a large one off the centre, a small one by the wall (a passage of
  #    0.75 m to it, just wider than the robot's 0.7 m).
  - - {center: [0.5, 0.3], radius: 0.6}
    - {center: [-1.2, -0.9], radius: 0.25}
  # 5: four scattered, 0.74-0.75 m passages between the first three.
  - - {center: [-1.3, 0.1], radius: 0.15}
    - {center: [-0.2, 0.2], radius: 0.2}
    - {center: [0.9, -0.1], radius: 0.2}
    - {center: [0.1, -1.3], radius: 0.2}
  # 6: a gate of two (a 0.75 m passage) and one below.
  - - {center: [-0.65, 0.6], radius: 0.3}
    - {center: [0.7, 0.6], radius: 0.3}
    - {center: [0.0, -1.0], radius: 0.35}
faults:
  sets: [[]]
diagnosis: [oracle]
camera: [false]
