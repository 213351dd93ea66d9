# The Sarasota railcar derailment (configs/sarasota.yaml) with airspace closed to the
# drones: a school between the staging area and the drop point, which the drone's route goes
# round, and a tank farm west of the line, both uploaded as exclusion fences.
# The paper's Sarasota railcar-derailment scenario (section 8.1).
# Local ENU frame: x east, y north, metres. The origin is a plausible point on the CSX line
# east of downtown Sarasota, Florida, near Fruitville Road (27.3380 N, 82.5280 W); it is
# not a surveyed incident position.
name: Sarasota railcar derailment, no-fly zones
incident: sarasota-nofly
origin: {lat: 27.3380, lon: -82.5280, alt_m: 5.0}
region: {xmin: -225, xmax: 325, ymin: -225, ymax: 225}
importance:
  kind: plume
  spill: [266.5, 30.0]
  sigma_x: 10
  sigma_y: 120
  wind: {k: 0.1, y0: 20}
  attraction: true
  offset: 1.0e-12
# What the railcar released: chlorine. Levels of concern: the EPA's AEGL values for a
# 60-minute exposure (AEGL-3 20 ppm, AEGL-2 2.0 ppm, AEGL-1 0.50 ppm; EPA AEGL tables,
# chlorine, CAS 7782-50-5). The importance keeps the paper's plume shape (its numbers stay);
# configs/sarasota_chlorine.yaml plans on the dispersion model instead.
chemical:
  name: chlorine
  molar_mass_g_mol: 70.9
  levels_ppm: {AEGL-3: 20, AEGL-2: 2.0, AEGL-1: 0.5}
control:
  gain: 1.0
  deadband_m: 0.02
  t_final_s: 600
  drop_tolerance_m: 0.1
staging: [-220, -140]
agents:
  - {id: drone-1, type: drone, speed_mps: 15, sysid: 1, altitude_m: 30,
     payload: {id: sensor-1, speed_mps: 1.25}}
  - {id: ugv-1, type: ground_robot, speed_mps: 1.25}
  - {id: ugv-2, type: ground_robot, speed_mps: 1.25}
  - {id: ugv-3, type: ground_robot, speed_mps: 1.25}
flight:
  climb_mps: 2.5
  descent_mps: 1.5
  accel_mps2: 5.0
  acceptance_radius_m: 0.5
  hold_s: 1.0
  no_fly_margin_m: 10
no_fly:
  - {name: school, polygon_enu: [[-110, -110], [-40, -110], [-40, -30], [-110, -30]]}
  - {name: tank farm, center_enu: [-100, 50], radius_m: 40}
ground:
  pose_rate_hz: 5
  replan_period_s: 0.2
