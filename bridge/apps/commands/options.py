"""The options several subcommands share: which autopilot flies and where its SITL build is.

`demo`, `sitl` and `faults` take ``--autopilot``, ``--px4`` and ``--ardupilot``; each option is
defined once here, as a typer ``Annotated`` alias, so the three read and behave alike. A command
writes ``px4: Px4PathOption = None`` and gets the option's flag, help and default display.
"""

from __future__ import annotations

from typing import Annotated, Optional

import typer
from typer.models import OptionInfo

__all__ = ["AUTOPILOT_KINDS_HELP", "ArduPilotPathOption", "AutopilotMixOption", "Px4PathOption", "autopilot_option"]

#: What each ``--autopilot`` value flies on; the commands that take a mix add it to this.
AUTOPILOT_KINDS_HELP = (
    "builtin (the kinematic simulator), px4 (one real PX4 SITL instance per vehicle), ardupilot "
    "(one real ArduCopter SITL instance per vehicle)"
)


def autopilot_option(help_text: str) -> OptionInfo:
    """The ``--autopilot`` option with this command's help (the default, ``builtin``, is the parameter's)."""
    info: OptionInfo = typer.Option("--autopilot", help=help_text)
    return info


#: ``--autopilot`` for the commands that also fly a mix of real autopilots by swarm or vehicle.
AutopilotMixOption = Annotated[
    str,
    autopilot_option(f"{AUTOPILOT_KINDS_HELP}, or a mix of the real ones by swarm or vehicle: S1=px4,S2=ardupilot."),
]

#: ``--px4``: where `bridge.backends.px4.find_px4` looks first.
Px4PathOption = Annotated[
    Optional[str],
    typer.Option(
        "--px4",
        help="PX4 SITL build folder or tarball (default: $SWARMCOVER_PX4_SITL, else ../shared/px4-sitl).",
        show_default=False,
    ),
]

#: ``--ardupilot``: where `bridge.backends.ardupilot.find_ardupilot` looks first.
ArduPilotPathOption = Annotated[
    Optional[str],
    typer.Option(
        "--ardupilot",
        help="ArduCopter SITL folder (arducopter and copter.parm) or tarball (default: "
        "$SWARMCOVER_ARDUPILOT_SITL, else ../shared/ardupilot-sitl).",
        show_default=False,
    ),
]
