"""The main job's sections (``foamsim demo``; ``foamsim.main_job`` runs them in turn and
writes the index): each turns one study's record into its Markdown lines for ``index.md``
and its files under ``--out``. ``validation`` (Fig. 4b and the paper's statements),
``consensus`` (Fig. 5, alpha sweep, robustness), ``fem`` (one FEM reference run), ``bound``
(the compare bound, its CI subset run in a child process), ``diagnosis`` (synthetic data
diagnosed blind); ``text`` formats numbers for them."""
