"""Package discovery, which pyproject.toml alone cannot express here: every package found under
swarm_emu/, vehicle/ and link/, plus the shipped scenarios (scenarios/, installed as
swarm_emu.shipped_scenarios by pyproject.toml's package-dir).  Everything else is in pyproject.toml."""

from setuptools import find_packages, setup

CODE = ["swarm_emu", "swarm_emu.*", "vehicle", "vehicle.*", "link", "link.*"]

setup(packages=find_packages(include=CODE) + ["swarm_emu.shipped_scenarios"])
