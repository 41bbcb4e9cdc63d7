"""Policies and learners. Policies see the environments only through observations and,
for rule-based ones, the sensor view (:mod:`safeplan.envs.sensors`)."""

from safeplan.agents.policies import POLICY_NAMES, ConstantPolicy, NoOpPolicy, Policy, make_policy
from safeplan.agents.rule_based import IDMMobil, RSSShield, StagedBraking

__all__ = [
    "POLICY_NAMES",
    "ConstantPolicy",
    "IDMMobil",
    "NoOpPolicy",
    "Policy",
    "RSSShield",
    "StagedBraking",
    "make_policy",
]
