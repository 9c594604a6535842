"""Floor parameters from logged runs (``chs-ocp estimate``): the log (:mod:`.log`), the
options (:mod:`.options`), the multiple-shooting least-squares program (:mod:`.problem`), its
covariance and identifiability (:mod:`.report`), and the fit (:mod:`.fit`)."""
