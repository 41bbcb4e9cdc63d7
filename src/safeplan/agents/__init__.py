"""Policies and learners. Policies see the environments only through observations
(and, for rule-based ones later, the sensor-like view the env exposes)."""

from safeplan.agents.policies import POLICIES, ConstantPolicy, NoOpPolicy, Policy, make_policy

__all__ = ["POLICIES", "ConstantPolicy", "NoOpPolicy", "Policy", "make_policy"]
