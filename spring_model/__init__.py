"""foamsim spring model: the paper's quasi-static spring network of Foambot modules.

Imports only numpy and scipy (scikit-sparse optionally, for CHOLMOD)."""
from .errors import ConvergenceError, InputError
from .layout import Layout, bent_levels, hex7, parse_layout, parse_setpoints, sheet, single
from .network import Network, build_network, lattice_positions, network_for
from .params import Params, default_params, free_radius, load_params
from .sensors import SensorReadings, sensor_readings
from .solvers import FastSolver
from .equilibrium import EquilibriumResult, solve_equilibrium

__all__ = [
    "ConvergenceError", "InputError", "Layout", "bent_levels", "hex7", "parse_layout",
    "parse_setpoints", "sheet", "single", "Network", "build_network", "lattice_positions",
    "network_for", "Params", "default_params", "free_radius", "load_params", "SensorReadings",
    "sensor_readings", "EquilibriumResult", "FastSolver", "solve_equilibrium",
]
