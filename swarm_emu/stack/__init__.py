"""A comms stack under test in the loop (``link.external``): the reference stack ``swarm-emu channel``,
the stack measured from outside (``measure``), and a link model fitted to what it did (``fit``)."""
