"""Tests of the rt package (C bundle, rig protocol, rig server)."""
