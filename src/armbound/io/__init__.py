"""Files in and out: the gains-file schema (:mod:`.config`) and its documentation, building a run
from it (:mod:`.build`), the bundled resources, the run folder's results and output folders, and
``armbound init``/``inspect``/``robots`` (:mod:`.starter`)."""
