"""Simulated NLOS captures (Mitsuba 3 + mitransient; built in issue 4).

Mitsuba and mitransient are imported only inside this package's rendering modules.
"""
