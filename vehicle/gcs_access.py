"""Who may change a vehicle through its MAVLink port, and how much anyone may ask of it.

Who may change the vehicle (``control``; reading is always open: telemetry, parameters, missions,
REQUEST_MESSAGE):

    read_only   nobody: no signing key, and the user did not open control (the default without a key)
    signed      frames signed with the run's key (the default with a key)
    open        anyone who can send to the port (``mavlink.gcs_control: open``, chosen on purpose)

A request that would change state (PARAM_SET, a command in CHANGING_COMMANDS) and is not allowed is
answered as refused (``vehicle.ground``): COMMAND_ACK DENIED, or PARAM_VALUE with the value still in
force, and at most one STATUSTEXT a second per source saying why and how to allow it.

Budgets (``Gate.admit``): every state-changing request, allowed or not, CHANGES_PER_S per source and
CHANGES_PER_S_ALL in all; whole parameter lists LISTS_PER_S per source; every other request READS_PER_S
per source.  Past them a request is counted (``flood``) and dropped unanswered, so a flood costs
neither the vehicle's steps nor the run folder's size.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink2

__all__ = [
    "Gate",
    "Budget",
    "CONTROL_MODES",
    "CHANGING_COMMANDS",
    "CHANGES_PER_S",
    "CHANGES_PER_S_ALL",
    "LISTS_PER_S",
    "READS_PER_S",
    "STATUSTEXT_EVERY_S",
]

CONTROL_MODES = ("read_only", "signed", "open")
CHANGING_COMMANDS = frozenset({mavlink2.MAV_CMD_INJECT_FAILURE})  # the commands acted on that change the vehicle
CHANGES_PER_S = 10.0  # state-changing requests one source may make a second (and as a burst)
CHANGES_PER_S_ALL = 40.0  # ... all sources together (a flood from many ports)
LISTS_PER_S = 1.0  # whole parameter lists one source may ask for a second (each is 13 frames out)
READS_PER_S = 50.0  # other requests answered per source a second (a flood of them is not answered one for one)
STATUSTEXT_EVERY_S = 1.0  # at most one refusal's (or notice's) STATUSTEXT per source this often
REFUSED = {
    "read_only": "Refused: read only. Sign, or --gcs-control open",
    "signed": "Refused: unsigned. Sign with the run's key",
}  # (a STATUSTEXT holds 50 characters)
_SEEN_MAX = 256


class Budget:
    """Token buckets: ``take(key, now_s)`` is True while ``key`` has a token left (``rate`` a second, as
    many at once); at most ``keys`` keys are held (the longest idle goes: a flood of made-up sources
    cannot grow it)."""

    def __init__(self, rate: float, keys: int = 256):
        self.rate, self.keys = rate, keys
        self._b: dict = {}

    def take(self, key, now_s: float) -> bool:
        tokens, last = self._b.get(key, (self.rate, now_s))
        tokens = min(self.rate, tokens + (now_s - last) * self.rate)
        ok = tokens >= 1.0
        if key not in self._b and len(self._b) >= self.keys:
            del self._b[min(self._b, key=lambda k: self._b[k][1])]
        self._b[key] = (tokens - 1.0 if ok else tokens, now_s)
        return ok


class Gate:
    """One port's control mode and budgets.  ``control`` None: signed with a key (``keyed``), else read only."""

    def __init__(self, control: str | None, keyed: bool):
        if control is None:
            control = "signed" if keyed else "read_only"
        if control not in CONTROL_MODES or (control == "signed" and not keyed):
            raise ValueError(f"control {control!r}: one of {', '.join(CONTROL_MODES)} ('signed' needs a key)")
        self.control = control
        self._changes, self._changes_all = Budget(CHANGES_PER_S), Budget(CHANGES_PER_S_ALL, keys=1)
        self._lists, self._reads = Budget(LISTS_PER_S), Budget(READS_PER_S)
        self._told = Budget(1.0 / STATUSTEXT_EVERY_S)
        self._seen: set = set()

    def may_change(self, signed: bool) -> bool:
        """Whether a state-changing request (``signed``: its signature checked with the run's key) is taken."""
        return self.control == "open" or (self.control == "signed" and signed)

    def admit(self, addr, now_s: float, changes: bool, listing: bool = False) -> bool:
        """Whether a request from ``addr`` is within its budgets (and takes from them); False: a flood."""
        if changes:
            return self._changes.take(addr, now_s) and self._changes_all.take(None, now_s)
        if not self._reads.take(addr, now_s):
            return False
        return not listing or self._lists.take(addr, now_s)

    def tell(self, addr, now_s: float) -> bool:
        """Whether a STATUSTEXT may go to ``addr`` now (one a second per source)."""
        return self._told.take(addr, now_s)

    def first(self, addr, what: str) -> bool:
        """Whether this is the first refusal of ``what`` from ``addr`` (an event; the rest are counted)."""
        key = (addr, what)
        if key in self._seen or len(self._seen) >= _SEEN_MAX:
            return False
        self._seen.add(key)
        return True

    @property
    def refusal(self) -> str:
        return REFUSED[self.control]
