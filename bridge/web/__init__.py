"""The operator's web view (`--web HOST:PORT` on `fly` and `demo`): one page and `/api/state`
served from the supervisor process, built only from the statuses the swarm processes publish.

It is read-only by construction: nothing here imports a link, a command or a flight
(`tests/test_layering.py` checks it), and the control loops run in other processes, so a slow
or vanished browser cannot slow them.

- `address`: the `--web` value, validated (`WebAddress`);
- `scene`: what does not change during a flight (area, no-fly zones, swarms, radii, colours);
- `board`: the latest statuses turned into the page's state, the cost history and the event log;
- `server`: the aiohttp server in its own thread (`WebServer`), the page in `static/`;
- `hosts`: the ``Host`` names the server answers (`HostCheck`), so a DNS-rebinding page cannot read it.
"""
