# The paper's pentagon (Example 2's area, swarms and starts) with a central no-fly disc:
# the free space F is the pentagon minus a circle of radius 1 m about (4, 3.5); the planner
# cuts the Voronoi cells with F and keeps every disc out of the zone.
name: paper-pentagon-disc
area:
  enu_m: [[1, 0], [6, 0], [8, 5], [5, 8], [0, 4]]
  exclusions:
    - {center_enu_m: [4.0, 3.5], radius_m: 1.0}
density: uniform
control: {dt_s: 0.1, tau_s: 0.1, avoidance: true, planner: safe, reference: preferred, max_steps: 5000}
swarms:
  - name: S1
    radius_m: 0.2
    max_speed_m_s: 1.0
    gain: 1.0
    vehicles: [{start_enu_m: [2, 1]}, {start_enu_m: [2, 1.5]}, {start_enu_m: [2.5, 1]}, {start_enu_m: [2.5, 1.5]}]
    start_region_enu_m: [[1.5, 0.5], [3.5, 0.5], [3.5, 2.5], [1.5, 2.5]]
  - name: S2
    radius_m: 0.2
    max_speed_m_s: 1.0
    gain: 1.0
    vehicles: [{start_enu_m: [5, 6]}, {start_enu_m: [5, 6.5]}, {start_enu_m: [5.5, 6]}, {start_enu_m: [5.5, 6.5]}]
    start_region_enu_m: [[4.5, 5.5], [6.0, 5.5], [6.0, 6.5], [4.5, 6.5]]
