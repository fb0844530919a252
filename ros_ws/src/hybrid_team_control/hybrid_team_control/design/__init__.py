"""Offline design (Section V.A-B): TP model transformation (65)-(68), LPV model and bounds (55), LMI
synthesis (76)/(78)-(80) and the design pipeline that writes gain artifacts (../artifact.py)."""
