"""Hostile input files for `swarmcover validate` (issue 24): generated, never stored."""
