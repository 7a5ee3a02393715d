"""Evaluation against Truth: trajectory and emitter errors, NEES, and the Cramér-Rao bound."""
