"""LIBERO as data: the offline install shim (config file, local assets) and the task catalogue.
Nothing here imports robosuite or MuJoCo; the simulator lives in `wizard_core.sim`.
"""
