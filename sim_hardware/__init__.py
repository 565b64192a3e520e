"""The simulated rig: a device behind real transports (pty serial, socketcand CAN on 127.0.0.1).

``SimRig`` runs in-process (tests), ``SimRigProcess`` runs ``wbv sim-rig`` as a subprocess.
``FAULTS`` names the faults it can be given. See docs/sim-rig.md.
"""
from sim_hardware.faults import FAULTS, FaultSpec, FaultSpecError, make_fault, parse_fault
from sim_hardware.params import RigParams
from sim_hardware.process import SimRigProcess, SimRigProcessError
from sim_hardware.rig import SimRig, SimRigError

__all__ = ["SimRig", "SimRigProcess", "SimRigProcessError", "SimRigError", "FAULTS", "FaultSpec",
           "FaultSpecError", "make_fault", "parse_fault", "RigParams"]
