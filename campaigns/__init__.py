"""The campaigns shipped with swarm-emu (YAML files); installed as ``swarm_emu.shipped_campaigns``."""
