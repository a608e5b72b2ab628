"""fcdl_sim: environments of the FCDL stack (pure Python cores) and their ROS nodes.

``import fcdl_sim`` only registers the Gymnasium ids (entry points are strings, so nothing
heavy is imported here): ``fcdl_sim/Chemical-v0`` and, once ``fcdl_sim.magnetic`` exists,
``fcdl_sim/Magnetic-v0``. Library calls (docs/api.md): :func:`make`, :func:`make_vec`,
:func:`factored_spec`, :func:`env_attr` (from :mod:`fcdl_sim.api`).
"""

from __future__ import annotations

import importlib.util

from gymnasium.envs.registration import register, registry

from fcdl_sim.api import env_attr, factored_spec, make, make_vec

__all__ = ["CHEMICAL_ID", "MAGNETIC_ID", "env_attr", "factored_spec", "make", "make_vec"]

CHEMICAL_ID = "fcdl_sim/Chemical-v0"
MAGNETIC_ID = "fcdl_sim/Magnetic-v0"

# --- Chemical (issue 3) --------------------------------------------------------------------
if CHEMICAL_ID not in registry:
    register(id=CHEMICAL_ID, entry_point="fcdl_sim.chemical:ChemicalEnv")

# --- Magnetic (robosuite; owned by the Magnetic teammate) ------------------------------------
# Registered by string only when the module exists; find_spec does not execute it, so robosuite
# is not imported here.
if MAGNETIC_ID not in registry and importlib.util.find_spec("fcdl_sim.magnetic") is not None:
    register(id=MAGNETIC_ID, entry_point="fcdl_sim.magnetic:MagneticEnv")
