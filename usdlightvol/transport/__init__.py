"""Light transport: Embree tracing, the probe integrator (paths, MIS, SH L1 projection), the radiance cache, stopping, validity."""
