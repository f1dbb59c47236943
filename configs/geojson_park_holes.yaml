# A park from a GIS: areas/park_two_holes.geojson is one Polygon of 120 m x 80 m with
# two holes, a pond and a playground; each hole is a no-fly zone. Two swarms of four start in
# opposite corners and cover the park around both.
#   swarmcover validate configs/geojson_park_holes.yaml
#   swarmcover simulate configs/geojson_park_holes.yaml --out out/park
#   swarmcover demo configs/geojson_park_holes.yaml --out out/demo-park   (the built-in simulator)
name: geojson-park-holes
origin: {lat_deg: 52.5125, lon_deg: 13.3500, alt_amsl_m: 35.0}
area: {file: areas/park_two_holes.geojson}
density: uniform
control: {dt_s: 0.1, tau_s: 1.0, avoidance: true, planner: safe, rate_hz: 10, max_steps: 6000}
swarms:
  - name: S1
    radius_m: 1.5
    max_speed_m_s: 3.0
    gain: 0.5
    altitude_m: 20.0
    vehicles: [{start_enu_m: [8, 8]}, {start_enu_m: [16, 8]}, {start_enu_m: [8, 16]}, {start_enu_m: [16, 16]}]
    start_region_enu_m: [[3, 3], [25, 3], [25, 20], [3, 20]]
  - name: S2
    radius_m: 1.5
    max_speed_m_s: 3.0
    gain: 0.5
    altitude_m: 25.0
    vehicles: [{start_enu_m: [112, 72]}, {start_enu_m: [104, 72]}, {start_enu_m: [112, 64]}, {start_enu_m: [104, 64]}]
    start_region_enu_m: [[95, 58], [117, 58], [117, 77], [95, 77]]
