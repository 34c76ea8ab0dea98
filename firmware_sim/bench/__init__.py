"""`mpcgen bench`: the generated solver against OSQP (Python and generated C) and DAQP.
``command`` parses the arguments, ``run`` is the room (spec, sequence, adapters/, harness, stats,
pil_hook, markdown, plot, output); the C timing main and its adapters live beside them."""
