"""Supervised jobs: one spawned worker process per job, leases and heartbeats with attempt fencing."""
