"""cohesive's shared vocabulary: the scenario schema, and later message types and frame formats.

Nothing here has behaviour beyond parsing and validating; the agent, the twin and the viewer all
speak through these types.
"""
