"""Expert demonstrations: the file format and its checks (`format`, `checks`), loading and saving (`demos`, whose
API this package re-exports: `from mairl_jax import data; data.load(path)`), converters from imitation and Minari
(`importers`, decoded in a child process by `import_worker`) and the command line (`cli`, `python -m
mairl_jax.data`)."""
from mairl_jax.data.demos import (ExpertTransitions, digest, from_episodes, from_expert, load, sample, save,
                                  summary, to_transitions)
from mairl_jax.data.format import DemoError, Demonstrations

__all__ = ["DemoError", "Demonstrations", "ExpertTransitions", "digest", "from_episodes", "from_expert", "load",
           "sample", "save", "summary", "to_transitions"]
