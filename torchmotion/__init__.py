"""torchmotion: recognise and predict ongoing human motions with probabilistic motion models.

The subpackages follow the pipeline (see ``DESIGN.md`` in the shared folder and README.md):
``data`` (recordings and readers), ``datasets`` (the embedded default and real-data adapters),
``functional`` (pure batched maths), ``align`` (formatting demonstrations), ``models``
(PPCA, ProMP, the motion-model database), ``online`` (onset, phase speed, intent, conditioning,
the MotionPredictor), ``evaluation`` (the paper's experiments) and ``training`` (Lightning; the only
place that imports it).

The top level stays light on purpose: ``import torchmotion`` does not import Lightning or matplotlib.
"""

__version__ = "0.1.0"

__all__ = ["__version__"]
