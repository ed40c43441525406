"""One folder per process: a thin main around a pure core from ohsn_common or the folder's core.py."""
