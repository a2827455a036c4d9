"""How often the coordinator repeats a plan, and to whom, by the plan's size (pure).

The coordinator used to send every part of its plan to every peer and ground station
every 0.1 s until 2 s after the plan's start: 30 copies. A plan of more than 8
vehicles or more than one leg travels in parts (docs/companion.md "More than 8
vehicles"): 28 messages for 100 vehicles in four stages, so 28 x 100 destinations x 10
a second = 28,000 datagrams a second from one companion, for 3 s, repeated to peers
that had acknowledged the plan long before.

Decision (and why):

* **Repeats go to the peers that have not acknowledged the plan** (its epoch and
  digest, ACCEPTED). An acknowledgement says the peer holds the whole plan; a copy to
  it is only load. A peer whose acknowledgement was lost keeps getting copies and
  acknowledges each, as before. Ground stations (which record the plan and do not
  acknowledge) get the first copy and then one a second.
* **The interval grows with the parts**: one copy every
  ``max(PLAN_REPEAT_S, parts / PLAN_PARTS_PER_S)`` seconds, at most
  :data:`PLAN_PARTS_PER_S` plan messages a second to any one destination. Plans of
  up to 5 parts keep the 0.1 s of before: every plan of 8 vehicles or fewer (the
  paper's cases among them) and 16 vehicles in up to four stages (2 FCFCA_PLAN + 3
  FCFCA_PLAN_STAGE). 28 parts (100 vehicles, four stages) go every 0.56 s.
* The reassembly keeps the parts of every copy (``formation.Reassembly``), so each
  copy fills the parts the previous ones lost: with a loss rate p and k copies a
  plan of m parts is incomplete with probability 1 - (1 - p^k)^m
  (:func:`incomplete_probability`), which grows with m only through the log. The
  price of the budget is the copies before the start: with the default
  ``plan_lead_s`` of 1 s a 28-part plan gets 2 (then 4 more, for a late switch, in
  the 2 s after), so at 20 % loss a formation of 100 wants ``plan_lead_s`` of about
  7 s (12 copies: incomplete with probability 1e-7, as 10 copies of a one-part plan).
  At 10 copies a second of all 28 parts to 99 peers the coordinator alone would
  send 28,000 datagrams a second.

Periodic messages (HEARTBEAT, FCFCA_PEER_STATE, FCFCA_STATUS) go out on the tick at
which their interval is due to within half a guidance period (:func:`due`). Against
the exact interval, a tick that ran a little less late than the one before read
"not yet" and the message waited a whole period: at ``state_rate_hz`` = ``rate_hz`` =
10 Hz the nine companions of the full stack sent their peer states at 6 Hz.
"""

from __future__ import annotations

#: the shortest interval between two copies of a plan (formation s)
PLAN_REPEAT_S = 0.1
#: copies go on this long after the plan's start (formation s): late receivers
PLAN_REPEAT_AFTER_START_S = 2.0
#: at most this many plan messages a second to one destination
PLAN_PARTS_PER_S = 50.0
#: a ground station gets a copy this often (formation s)
PLAN_GCS_REPEAT_S = 1.0


def plan_repeat_s(parts: int) -> float:
    """Formation seconds between two copies of a plan of ``parts`` messages."""
    if parts < 1:
        raise ValueError(f"parts: a plan is at least one message, got {parts!r}")
    return max(PLAN_REPEAT_S, parts / PLAN_PARTS_PER_S)


def incomplete_probability(parts: int, copies: int, loss: float) -> float:
    """The chance that ``copies`` copies of a plan of ``parts`` messages, each message
    lost with probability ``loss`` independently, leave a receiver without every part."""
    return 1.0 - (1.0 - loss ** copies) ** parts


def due(now_s: float, last_s: float, interval_s: float, period_s: float) -> bool:
    """A message sent every ``interval_s`` (last at ``last_s``) is due on the tick at
    ``now_s`` of a loop ticking every ``period_s``: to within half a period, so tick
    jitter neither skips a period nor sends twice in one."""
    return now_s - last_s >= interval_s - 0.5 * period_s
