"""Components for jaxsim from outside its package: an example of what a study's
``components`` key imports (docs/api.md, "Components").

Put this directory on ``PYTHONPATH`` (or install it), then name a module in a study::

    components = ["jaxsim_examples.saturated"]
    [params]
    controller = "saturated_flatness"
"""

__version__ = "0.1"
