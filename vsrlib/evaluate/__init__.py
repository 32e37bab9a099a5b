"""Ground truth against estimates: the only code that reads both (docs/architecture.md).

One module per stage: :mod:`.imaging` (the virtual head itself), :mod:`.focus`,
:mod:`.fixation`, :mod:`.stereo`, :mod:`.mapping`, :mod:`.ablation`; their public functions are re-exported here.
"""

from vsrlib.evaluate.imaging import *  # noqa: F401,F403
from vsrlib.evaluate.focus import *  # noqa: F401,F403
from vsrlib.evaluate.fixation import *  # noqa: F401,F403
from vsrlib.evaluate.mapping import *  # noqa: F401,F403
from vsrlib.evaluate.stereo import *  # noqa: F401,F403
from vsrlib.evaluate.ablation import *  # noqa: F401,F403
