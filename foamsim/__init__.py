"""foamsim's application layer: the command line (``cli``: the argument tree and the one
error -> exit status mapping; ``commands``: the subcommands), the main job (``main_job``
running the ``sections``, one module each; ``demo``), report writers and figures
(``figures*``, ``report_compare``), output locations (``outputs``), progress display
(``progress``) and the rendering adapter (``render``).

It may import every library package (``spring_model``, ``meshes``, ``fem_reference``,
``comparisons``); none of them imports it. The library returns records and reports progress
through callbacks; only this package parses arguments, prints, plots, renders or writes
result files.
"""
