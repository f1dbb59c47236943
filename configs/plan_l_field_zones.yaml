# An L-shaped field drawn in QGroundControl: the geofence of areas/l_field.plan has an
# L-shaped inclusion polygon (80 m arms, 30 m wide), an exclusion polygon (a shed, 16 m x 12 m,
# in the east arm) and an exclusion circle (a tree, 6 m radius, in the north arm). Every zone is
# respected: the planner cuts each swarm's Voronoi cells with F = the L minus both zones, heads
# for targets it can reach along free paths, and keeps every disc out of the zones and inside
# the L. Three swarms start in the three ends of the L.
#   swarmcover validate configs/plan_l_field_zones.yaml      (lists the zones)
#   swarmcover simulate configs/plan_l_field_zones.yaml --out out/l_plan
#   swarmcover demo configs/plan_l_field_zones.yaml --out out/demo-l   (the built-in simulator)
name: l-field-plan-zones
origin: {lat_deg: 46.7905, lon_deg: -71.3870, alt_amsl_m: 60.0}
area: {file: areas/l_field.plan, polygon: geofence}
density: uniform
control: {dt_s: 0.1, tau_s: 1.0, avoidance: true, planner: safe, rate_hz: 10, max_steps: 6000}
swarms:
  - name: east
    radius_m: 1.0
    max_speed_m_s: 3.0
    gain: 0.5
    altitude_m: 15.0
    vehicles: [{start_enu_m: [72, 6]}, {start_enu_m: [72, 12]}, {start_enu_m: [72, 18]}, {start_enu_m: [72, 24]}]
    start_region_enu_m: [[66, 2], [78, 2], [78, 28], [66, 28]]
  - name: north
    radius_m: 1.0
    max_speed_m_s: 3.0
    gain: 0.6
    altitude_m: 20.0
    vehicles: [{start_enu_m: [8, 72]}, {start_enu_m: [16, 72]}, {start_enu_m: [24, 72]}]
    start_region_enu_m: [[2, 66], [28, 66], [28, 78], [2, 78]]
  - name: corner
    radius_m: 1.0
    max_speed_m_s: 3.0
    gain: 0.7
    altitude_m: 25.0
    vehicles: [{start_enu_m: [6, 6]}, {start_enu_m: [12, 6]}, {start_enu_m: [6, 12]}, {start_enu_m: [12, 12]}]
    start_region_enu_m: [[2, 2], [18, 2], [18, 18], [2, 18]]
