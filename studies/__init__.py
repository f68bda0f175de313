"""foamsim studies: the experiments and checks run on the library packages (the paper's
validation and consensus experiments, the paper check, the solver benchmark, the FEM
mesh-convergence, cross-release and plane-strain checks, the FEM worker processes' entry
points). Each study takes parameters (and a progress callback) and returns a record; files
are written by the application package ``foamsim``. This ``__init__`` imports nothing."""
