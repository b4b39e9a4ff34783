"""Polhemus Liberty: wire protocol, serial driver, virtual Liberty, acquisition, recording and replay.

Imports neither `mapping` nor Rerun; everything here speaks tracker-frame centimetres.
"""
