"""Ground truth against estimates: the only code that reads both (docs/architecture.md).

One module per stage: :mod:`.imaging` (the virtual head itself), :mod:`.focus`,
:mod:`.fixation`, :mod:`.stereo`, :mod:`.mapping`, :mod:`.reconstruction` (a whole run of the loop),
:mod:`.precision` (error against the fraction kept, as the merge filter is relaxed),
:mod:`.ablation`; their public functions are re-exported here. :mod:`.motorcycle` (the
real-data check) is imported on its own.
"""

from vsrlib.evaluate.imaging import *  # noqa: F401,F403
from vsrlib.evaluate.focus import *  # noqa: F401,F403
from vsrlib.evaluate.fixation import *  # noqa: F401,F403
from vsrlib.evaluate.mapping import *  # noqa: F401,F403
from vsrlib.evaluate.stereo import *  # noqa: F401,F403
from vsrlib.evaluate.reconstruction import *  # noqa: F401,F403
from vsrlib.evaluate.precision import *  # noqa: F401,F403
from vsrlib.evaluate.ablation import *  # noqa: F401,F403
