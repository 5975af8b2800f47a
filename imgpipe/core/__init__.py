"""The pure core: arrays in, arrays (or small frozen results) out; no files, devices or configuration.

- :mod:`imgpipe.core.register`: features, matching, model fit and selection, fit quality.
- :mod:`imgpipe.core.masks`: rect / circle / polygon / image -> mask and bounding box.
- :mod:`imgpipe.core.output`: the composed warp to the 500x500 output, and the plain reference path.
- :mod:`imgpipe.core.qa`: focus, exposure and glare metrics, and their verdict.
- :mod:`imgpipe.core.options`: the option types a part's TOML sets (``Limits``, ``QAThresholds``, ...), without OpenCV.
"""
