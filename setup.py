"""Package discovery, which pyproject.toml alone cannot express here: every package found under
swarm_emu/, vehicle/ and link/, plus the shipped scenarios and campaigns (scenarios/ and campaigns/,
installed as swarm_emu.shipped_scenarios and swarm_emu.shipped_campaigns by pyproject.toml's package-dir).  Everything else is in pyproject.toml."""

from setuptools import find_packages, setup

CODE = ["swarm_emu", "swarm_emu.*", "vehicle", "vehicle.*", "link", "link.*"]

setup(packages=find_packages(include=CODE) + ["swarm_emu.shipped_scenarios", "swarm_emu.shipped_campaigns"])
