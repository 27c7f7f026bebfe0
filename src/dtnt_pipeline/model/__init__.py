"""Stage-1 DenseTNT model: features, batches, VectorNet encoder, heads, loss, inference (tensors, not files)."""
