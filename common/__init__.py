"""What both the host and the HIL need, below both: the protocol codec runtime, reference
pacing, UMBmark maths, run metrics and the truth layout (see docs/design.md, "Layers")."""
