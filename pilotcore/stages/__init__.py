"""One module per DVC stage: its configuration, what it computes and what it writes."""
