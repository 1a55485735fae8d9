"""The experts that fly the aircraft: the NDI body-rate controller and the synthetic pilot."""
