"""Building blocks shared by several model families (attention, embeddings, dummy inputs)."""
