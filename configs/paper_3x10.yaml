# Three swarms of ten vehicles (radius 0.2 m) in three corners of the paper's pentagon: the
# dense case where Algorithm 1's LP becomes infeasible and the planner falls back to
# minimising the worst constraint violation.
#   swarmcover montecarlo configs/paper_3x10.yaml --runs 100 --seed 1 --out out/mc3x10
# start_enu_m: one fixed draw for `simulate`; the Monte Carlo draws inside start_region_enu_m.
name: paper-3x10
area: {enu_m: [[1, 0], [6, 0], [8, 5], [5, 8], [0, 4]]}
density: uniform
control: {dt_s: 0.1, tau_s: 0.1, avoidance: true, planner: safe, reference: preferred, max_steps: 3000}
swarms:
  - name: S1          # the south-west corner, between (1, 0) and (0, 4)
    radius_m: 0.2
    max_speed_m_s: 1.0
    gain: 1.0
    start_region_enu_m: [[1.2, 0.3], [3.2, 0.3], [3.2, 2.1], [0.8, 2.1]]
    vehicles:
      - {start_enu_m: [1.5, 0.6]}
      - {start_enu_m: [2.0, 0.6]}
      - {start_enu_m: [2.5, 0.6]}
      - {start_enu_m: [3.0, 0.6]}
      - {start_enu_m: [1.5, 1.1]}
      - {start_enu_m: [2.0, 1.1]}
      - {start_enu_m: [2.5, 1.1]}
      - {start_enu_m: [3.0, 1.1]}
      - {start_enu_m: [1.5, 1.6]}
      - {start_enu_m: [2.0, 1.6]}
  - name: S2          # the south-east corner, (6, 0)
    radius_m: 0.2
    max_speed_m_s: 1.0
    gain: 1.0
    start_region_enu_m: [[4.4, 0.3], [5.8, 0.3], [6.5, 2.1], [4.4, 2.1]]
    vehicles:
      - {start_enu_m: [4.6, 0.6]}
      - {start_enu_m: [5.1, 0.6]}
      - {start_enu_m: [5.6, 0.6]}
      - {start_enu_m: [4.6, 1.1]}
      - {start_enu_m: [5.1, 1.1]}
      - {start_enu_m: [5.6, 1.1]}
      - {start_enu_m: [4.6, 1.6]}
      - {start_enu_m: [5.1, 1.6]}
      - {start_enu_m: [5.6, 1.6]}
      - {start_enu_m: [6.1, 1.6]}
  - name: S3          # the north corner, (5, 8)
    radius_m: 0.2
    max_speed_m_s: 1.0
    gain: 1.0
    start_region_enu_m: [[3.8, 5.2], [6.4, 5.2], [6.0, 6.6], [4.6, 6.6]]
    vehicles:
      - {start_enu_m: [4.2, 5.5]}
      - {start_enu_m: [4.7, 5.5]}
      - {start_enu_m: [5.2, 5.5]}
      - {start_enu_m: [5.7, 5.5]}
      - {start_enu_m: [4.7, 6.0]}
      - {start_enu_m: [5.2, 6.0]}
      - {start_enu_m: [5.7, 6.0]}
      - {start_enu_m: [4.9, 6.4]}
      - {start_enu_m: [5.4, 6.4]}
      - {start_enu_m: [5.9, 6.4]}
