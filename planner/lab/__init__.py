"""The planner's lab: figures, animation, sweeps, the paper's experiment format and the CLI.

Everything here reads the pure method (planner.scenario, strategies, integrals, ...) and
its RunRecords; nothing in the method imports the lab. Shared drawing helpers live in
planner.lab.plotting.
"""
