"""Studies over many bakes: the speed/accuracy trade-off sweep (tradeoff), the LUT report
(lut_report) and the plots (plots).
"""
