"""Learning: the NDI sweep (step 0), then behaviour cloning, C-DAgger, transfer and residual TD3."""
