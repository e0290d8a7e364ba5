from swarm_emu.cli import entry

entry()
