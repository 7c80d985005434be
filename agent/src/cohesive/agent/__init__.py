"""cohesive's robot side: the update laws and the trajectory each robot runs from its own sensors.

It depends on cohesive.protocols and numpy only, so it installs on a robot's companion computer.
"""
