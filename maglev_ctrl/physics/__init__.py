"""The physics: validated parameters, the aerodynamic tables, the rail irregularity, the one
CasADi model of vehicle, magnets, controller and girders, its trimmed equilibrium, and the
named run-time inputs. Imports nothing above it (only ``errors``)."""
