"""Policies: the baseline, the look-ahead controller and the holding strategies, and their registry.

Every policy is registered here by :func:`register_policy` (one line a policy) and built by
:func:`make_policy` (``make_policy("forward-headway", gain=0.4)`` or
``make_policy("forward-headway:gain=0.4")``); :mod:`safestop.policies.registry` is the one place
that builds, checks and describes policies for every command.
"""

from __future__ import annotations

from safestop.policies.base import Policy
from safestop.policies.baseline import TimetablePolicy
from safestop.policies.holding import (
    ForwardHeadwayPolicy,
    NoControlPolicy,
    ScheduleHoldingPolicy,
    SelfCoordinatingPolicy,
    TwoWayPolicy,
)
from safestop.policies.lookahead import LookaheadPolicy
from safestop.policies.lookahead_headway import HeadwayLookaheadPolicy
from safestop.policies.params import PolicyParams, param
from safestop.policies.registry import (
    POLICIES,
    check_policy,
    has_param,
    make_policy,
    parse_policy,
    policy_class,
    policy_parameters,
    register_policy,
)

__all__ = [
    "POLICIES",
    "ForwardHeadwayPolicy",
    "HeadwayLookaheadPolicy",
    "LookaheadPolicy",
    "NoControlPolicy",
    "Policy",
    "PolicyParams",
    "ScheduleHoldingPolicy",
    "SelfCoordinatingPolicy",
    "TimetablePolicy",
    "TwoWayPolicy",
    "check_policy",
    "has_param",
    "make_policy",
    "param",
    "parse_policy",
    "policy_class",
    "policy_parameters",
    "register_policy",
]

register_policy(TimetablePolicy)
register_policy(NoControlPolicy)
register_policy(ForwardHeadwayPolicy)
register_policy(TwoWayPolicy)
register_policy(SelfCoordinatingPolicy)
register_policy(ScheduleHoldingPolicy)
register_policy(LookaheadPolicy)
register_policy(HeadwayLookaheadPolicy)
