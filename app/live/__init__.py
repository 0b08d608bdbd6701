"""The live 3D view: viser scene, frame publisher/receiver, relay and GUI panel (docs/live-view.md)."""
