"""A comms stack under test in the loop (``link.external``).

channel    ``swarm-emu channel``: the reference stack over UDP or Zenoh (the link model out of process)
radio      ``swarm-emu radio``: reference serial radios (ptys, a baud rate, a shared channel)
measure    the stack measured from outside (what was sent against what arrived)
fit        a link model fitted to what it did (``swarm-emu fit-link``)
commands   the command lines of channel, radio and fit-link
"""
