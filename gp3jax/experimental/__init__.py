"""Options that were measured to give nothing on the main path, kept reachable (their flags and config fields
still work) but out of the main modules. Each module says which result retired it."""
