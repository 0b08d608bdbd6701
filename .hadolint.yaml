# DL3013: the one unpinned install is the project itself (its dependencies are pinned in pyproject.toml).
ignored:
  - DL3013
failure-threshold: info
