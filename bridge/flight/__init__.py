"""The flight controller of one swarm (`controller.SwarmFlight`), its foreign tracks and filters."""
