"""`mpcgen report`: the paper's experiments through the generated C (``run``) and their figures
(``figures``)."""
