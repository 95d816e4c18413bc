"""The sweep engine: batching over devices, config schema, stores and output."""
