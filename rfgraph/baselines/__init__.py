"""Baselines to compare against: the seed paper's two-step method and closed-form geometry
(trilateration, TDOA multilateration, their Fisher information)."""
