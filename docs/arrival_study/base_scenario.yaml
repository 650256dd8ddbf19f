name: scenario1
description: 'Thesis scenario 1: nominal, no faulty wheel'
duration_s: 60.0
start: [0.5, 1.0, 0.0]
goal: [-0.5, -1.5, -0.5235987755982988]
control_heading: true
position_tolerance_m: 0.02
heading_tolerance_rad: 0.03490658503988659
workspace:
  center: [0.0, 0.0]
  radius: 2.5
  obstacles:
  - center: [-0.6, 1.2]
    radius: 0.1
  - center: [0.4, 0.1]
    radius: 0.2
  allow_blocked_passages: false
robot:
  total_mass_kg: 25.403
  yaw_inertia_kgm2: 6.107
  wheel_radius_m: 0.05
  roller_radius_m: 0.014
  wheel_inertia_kgm2: 0.00175
  roller_inertia_kgm2: 9.8e-06
  wheel_positions_m:
  - [0.228, 0.158]
  - [0.228, -0.158]
  - [-0.228, 0.158]
  - [-0.228, -0.158]
  roller_angles_deg: [-45.0, 45.0, 45.0, -45.0]
  mu_static: 0.6
  gravity_mps2: 9.81
  wheel_damping_Nms: 0.01
  torque_limit_Nm: 5.0
  motor_supply_voltage_V: 24.0
  motor_torque_constant_NmpA: 0.0335
  gear_ratio: 25.837912087912088
  motor_resistance_ohm: 0.942
  robot_radius_m: 0.35
faults:
  wheels: []
  kinds: []
  oracle_delay_s: 0.0
diagnosis: oracle
excitation:
  enabled: true
  isolation_bound_s: 0.3
  onset_settle_s: 0.3
  speed_mps: 0.15
  yaw_rate_radps: 0.6
  ramp_s: 0.25
  cruise_distance_m: 0.05
  brake_s: 0.3
  brake_acceleration_mps2: 1.0
  velocity_gain_per_s: 2.0
  clearance_m: 0.05
  max_requests: 4
  cooldown_s: 0.5
  competitors: 3
  health_check_at_goal: false
camera:
  enabled: false
  latency_s: 0.0
  sensor:
    width: 640
    height: 640
    fov_y_deg: 74.0
    height_m: 4.0
    x_m: 0.0
    y_m: 0.0
    yaw_deg: 0.0
    frame_rate_hz: 30.0
    near_m: 0.1
    far_m: 20.0
    render_offset_px: [-0.5, -0.5]
    renderer_name: vtk
    roi: true
  detection_faults:
    drop_probability: 0.0
    occlusions: []
    seed: 0
  imaging:
    preset: lab
    seed: 0
actuator_time_constant_s: 0.005
simulation:
  simulator_config:
    integration_scheme: runge_kutta3
    max_step_size: 0.1
    accuracy: 0.01
    use_error_control: true
    start_time: 0.0
    target_realtime_rate: 0.0
    publish_every_time_step: false
  witness_accuracy: 0.0001
  witness_lookahead: true
log_period_s: 0.01
