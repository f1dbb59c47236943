# An L-shaped field (40 m arms, 15 m wide) with a rectangular no-fly zone (a shed) in the east arm
# and a no-fly circle (a tree, 3 m) in the north arm. The area is non-convex: the
# planner cuts each swarm's Voronoi cells with F = the L minus both zones, heads for targets
# it can reach along free paths, and keeps every disc out of the zones and inside the L.
# Three swarms of 3-4 vehicles start in the three ends of the L.
name: l-field-zones
area:
  enu_m: [[0, 0], [40, 0], [40, 15], [15, 15], [15, 40], [0, 40]]
  exclusions:
    - enu_m: [[22, 4], [30, 4], [30, 10], [22, 10]]
    - {center_enu_m: [7.0, 28.0], radius_m: 3.0}
density: uniform
control: {dt_s: 0.1, tau_s: 0.1, avoidance: true, planner: safe, reference: preferred, max_steps: 3000}
swarms:
  - name: east
    radius_m: 0.5
    max_speed_m_s: 2.0
    gain: 1.0
    vehicles: [{start_enu_m: [36, 3]}, {start_enu_m: [36, 6]}, {start_enu_m: [36, 9]}, {start_enu_m: [36, 12]}]
    start_region_enu_m: [[33, 1], [39, 1], [39, 14], [33, 14]]
  - name: north
    radius_m: 0.5
    max_speed_m_s: 2.0
    gain: 1.2
    vehicles: [{start_enu_m: [4, 36]}, {start_enu_m: [8, 36]}, {start_enu_m: [12, 36]}]
    start_region_enu_m: [[1, 33], [14, 33], [14, 39], [1, 39]]
  - name: corner
    radius_m: 0.5
    max_speed_m_s: 2.0
    gain: 1.4
    vehicles: [{start_enu_m: [3, 3]}, {start_enu_m: [6, 3]}, {start_enu_m: [3, 6]}, {start_enu_m: [6, 6]}]
    start_region_enu_m: [[1, 1], [9, 1], [9, 9], [1, 9]]
