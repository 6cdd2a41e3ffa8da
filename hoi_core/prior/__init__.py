"""Uses of the G-HOP interaction prior (:mod:`hoi_core.models.ghop`; docs/ghop.md).

:mod:`hoi_core.prior.sample`: category-conditioned hand-object pairs (``hoi prior sample``), written as
Result folders the add-on imports, with the diversity figure of the thesis (Fig. 7.12).
"""
