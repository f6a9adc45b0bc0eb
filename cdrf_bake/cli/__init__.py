"""The command line on top of everything: ``main`` (the parser, dispatch and the one place errors
become exit codes), one module per command (``add_parser(sub)``, ``run(args)``) and ``common``
(the Parser class, output and warning helpers the commands share).
"""
