"""balbot host: protocol codec, robot link, and the `balbot` command line."""
