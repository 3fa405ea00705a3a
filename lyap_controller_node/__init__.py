"""Decentralized excitation control laws (pure numpy cores) and their ROS node.

A law knows only its own machine: its parameters and power-flow operating point
(``LocalContext``), its PMU frames and its state estimate.  It never imports the simulator.
"""
