"""`mpcgen bench`: the generated solver against OSQP (Python and generated C) and DAQP (``run``),
with the C timing mains and adapters beside it."""
