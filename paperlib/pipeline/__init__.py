"""Runs as jobs and data: their kinds and folders, fingerprints, launching, the papermill kernels, the results store."""
