"""cohesive's network side: the object model, gain design and stability, and offline simulation."""
