"""What several test folders share (``pythonpath = tests`` in pyproject.toml):

* ``hostile``: good drone states and a batch of bad messages with the drop reason each must get;
* ``processes``: a ground station and agent processes on loopback for the over-Zenoh tests;
* ``agents``: those agents (``python -m helpers.agents``);
* ``integrity_mission``: a real mission to attack, and an outsider's Zenoh session to attack it with.
"""
