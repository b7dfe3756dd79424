"""The application layer: configuration files and the runner behind each command.

The library (:mod:`papercd.plant`, :mod:`~papercd.control`, :mod:`~papercd.analysis`,
:mod:`~papercd.tuning`, :mod:`~papercd.sim`) takes arrays and objects and returns
results; this package connects it to files. One module per command:

* :mod:`papercd.app.config`: the TOML schema of a closed-loop simulation
  (``papercd simulate``, ``analyze``, ``tune``, ``sweep``), its one-line errors
  and the objects it builds;
* :mod:`papercd.app.simulate`, :mod:`~papercd.app.analyze`, :mod:`~papercd.app.tune`,
  :mod:`~papercd.app.cd`, :mod:`~papercd.app.sweep`, :mod:`~papercd.app.identify`,
  :mod:`~papercd.app.identify_cd`: what each command writes;
* :mod:`papercd.app.runtime_config`: the models of the OPC UA twin and runtime files
  (``papercd twin``, ``run``; the runtime itself is :mod:`papercd.runtime`);
* :mod:`papercd.app.docs`: the configuration reference, generated from all of these models.

``papercd reproduce`` lives in :mod:`papercd.report`.
"""

__all__: list[str] = []
