"""Problem P4 of chapter 6 as a cvxpy SDP (DPP: compiled once, parameters updated per step)."""

from smpc.sdp.p4 import Level, P4Data, P4Problem, P4Solution

__all__ = ["Level", "P4Data", "P4Problem", "P4Solution"]
