"""The command line on top of everything: parsing, dispatch and the mapping of errors to exit codes.
"""
