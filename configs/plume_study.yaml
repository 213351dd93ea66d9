# The plume study's base (docs/plume_study.md): configs/chlorine_tank.yaml without its
# `truth` (planner sweep's prior.* parameters make the importance the team is told wrong
# and keep this plume as the truth), the plume weighted to hold 77 % of phi's mass (a team
# sent to cover the plume), a 400 s horizon, 300 particles and one reading every 5 s per
# agent, so the sweep fits in a few minutes on two shared cores.
# configs/plume_study_even.yaml is the same with the plume at 40 % of phi's mass.
name: Plume study base (chlorine tank, made up)
incident: chlorine
origin: {lat: 40.0, lon: -75.0, alt_m: 20.0}
region: {xmin: -500, xmax: 500, ymin: -400, ymax: 400}
importance:
  kind: plume
  sources:
  - position: [-150, -100]
    rate_gps: 200
  wind: {from_deg: 240, speed_mps: 4, k: 0.1, front_upwind_m: 10}
  sigma_x: 25
  sigma_y: 150
  weights: {plume: 200, attraction: 1, offset: 1}
estimation: {period_s: 10, replan_m: 20, reading_rate_hz: 0.2, noise_ppm: 0.05, noise_rel: 0.1,
  threshold_ppm: 0.1, particles: 300, components: 4, source_sd_m: 120, wind_sd_deg: 40}
control: {gain: 1.0, deadband_m: 0.02, t_final_s: 400, drop_tolerance_m: 0.5}
staging: [-480, -380]
agents:
- id: drone-1
  type: drone
  speed_mps: 12
  sysid: 1
  altitude_m: 30
  payload: {id: sensor-1, speed_mps: 1.25}
- id: drone-2
  type: drone
  speed_mps: 12
  sysid: 2
  altitude_m: 35
  payload: {id: sensor-2, speed_mps: 1.25}
- {id: ugv-1, type: ground_robot, speed_mps: 1.5}
- {id: ugv-2, type: ground_robot, speed_mps: 1.5}
- {id: ugv-3, type: ground_robot, speed_mps: 1.5}
