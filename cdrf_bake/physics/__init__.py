"""sigma0 from physics: the Monte Carlo sphere simulator (scatter) and the least-RMS fit of sigma0
to its spheres or to measured data (fit).
"""
