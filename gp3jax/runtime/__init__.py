"""What every stage may use and none depends on for its results: the persistent compilation cache
(`compile_cache`), the devices a batch is spread over (`devices`), several hosts as one JAX runtime (`distributed`)
and the device, versions and command stamped into results files (`provenance`). Import the modules; this package
re-exports nothing."""
