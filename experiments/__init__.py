"""Studies that use the library (:mod:`sim`, :mod:`controllers`): the §8 reproduction of
[MB08] (:mod:`experiments.reproduce`, with its plan, tables, figures and report) and the
cached parallel sweeps it runs on (:mod:`experiments.sweep`). Nothing in the library imports
this package."""
