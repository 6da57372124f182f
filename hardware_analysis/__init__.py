"""The hardware side's analysis, without JAX: EMG captures processed by eq. 5 into the paper's
Tables 2–6 (`hardware_analysis.emg`), the bridge's cycle logs (`hardware_analysis.bridge_log`),
and the paper's published tables (`hardware_analysis.paper`). numpy, scipy and matplotlib only,
so it runs on a lab laptop or the Pi.
"""
