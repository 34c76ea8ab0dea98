"""`mpcgen report`: the paper's experiments through the generated C.  ``command`` parses the
arguments, ``run`` is the room (spec, flights, metrics, figures, markdown, output)."""
