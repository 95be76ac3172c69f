"""Offline design studies (sections 4.3, 4.5, 4.6): GA + LQG, mixed H2/Hinf by LMI, full-car Hinf and controller order reduction."""
