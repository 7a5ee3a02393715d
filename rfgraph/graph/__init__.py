"""The factor graph: variable keys, measurements as graph rows, and the assembler that turns
records into factors and initial values (shared by the batch smoother, the online estimator
and the CRLB)."""
