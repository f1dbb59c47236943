# The shipped Example 2 (paper_example2_geo.yaml) with each swarm's planner on a host of its own:
# S1's planner listens on 127.0.0.2, S2's on 127.0.0.3. On Linux all of 127.0.0.0/8 is loopback,
# so on one machine the two addresses stand in for two operators' hosts (docs/MULTIHOST.md):
#   swarmcover sitl configs/paper_example2_geo_hosts.yaml                     # the vehicles send to each url's address
#   swarmcover fly configs/paper_example2_geo_hosts.yaml --swarm S1 --land-at-end   # "host" 127.0.0.2
#   swarmcover fly configs/paper_example2_geo_hosts.yaml --swarm S2 --land-at-end   # "host" 127.0.0.3
# On real machines each operator writes udpin:0.0.0.0:PORT (or the host's own address) for its own
# swarm, and the vehicles send to that host (swarmcover sitl --planner-host S1=ADDR,S2=ADDR).
name: paper-example-2-geo-hosts
origin: {lat_deg: 52.4735, lon_deg: 13.4010, alt_amsl_m: 45.0}
area:
  latlon_deg:
    - [52.4735000, 13.4011472]   # ( 10,  0) m
    - [52.4735000, 13.4018830]   # ( 60,  0) m
    - [52.4739493, 13.4021773]   # ( 80, 50) m
    - [52.4742189, 13.4017358]   # ( 50, 80) m
    - [52.4738595, 13.4010000]   # (  0, 40) m
density: uniform
control: {dt_s: 0.1, tau_s: 1.0, avoidance: true, planner: safe, reference: preferred, rate_hz: 10, max_steps: 6000}
swarms:
  - name: S1
    radius_m: 2.0
    max_speed_m_s: 3.0
    gain: 1.0
    altitude_m: 20.0
    safety_margin_m: 0.5
    vehicles:                 # one mission's listening ports are distinct, whatever the host
      - {start_enu_m: [20, 10], url: "udpin:127.0.0.2:14540"}
      - {start_enu_m: [20, 15], url: "udpin:127.0.0.2:14541"}
      - {start_enu_m: [25, 10], url: "udpin:127.0.0.2:14542"}
      - {start_enu_m: [25, 15], url: "udpin:127.0.0.2:14543"}
    start_region_enu_m: [[15, 5], [35, 5], [35, 25], [15, 25]]
  - name: S2
    radius_m: 2.0
    max_speed_m_s: 3.0
    gain: 1.0
    altitude_m: 20.0
    safety_margin_m: 0.5
    vehicles:
      - {start_enu_m: [50, 60], url: "udpin:127.0.0.3:14544"}
      - {start_enu_m: [50, 65], url: "udpin:127.0.0.3:14545"}
      - {start_enu_m: [55, 60], url: "udpin:127.0.0.3:14546"}
      - {start_enu_m: [55, 65], url: "udpin:127.0.0.3:14547"}
    start_region_enu_m: [[45, 55], [60, 55], [60, 65], [45, 65]]
