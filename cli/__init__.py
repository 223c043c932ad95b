"""The `balbot` command line: the top layer, the only one that imports both host and hil."""
