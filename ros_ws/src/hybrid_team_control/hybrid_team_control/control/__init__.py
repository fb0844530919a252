"""Run-time control (Sections IV-V.C), what every control step runs: the reference models and
formation plan (27)-(30), the augmented error systems (43)/(44), the follower gait, the PDC law (69)
with its TP weights (68), and their compiled kernels. Imports no LMI or TP-transformation code."""
