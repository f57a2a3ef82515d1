"""The study: a run end to end with its summary, metrics of recorded runs, experiments of several runs
(with/without DAC, sweeps, the in-process check), figures and the results report; runs from Python
(`notebook`), Foxglove layouts (`layouts`) and the live view (`live`).
"""
