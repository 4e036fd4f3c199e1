"""Missions: the item type, checks, storage, and the runner that sequences them (AP_Mission style)."""
