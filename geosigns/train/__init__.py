"""Training the detector: the feature network on GTSRB, forest + head from few examples, the window gate.

Nothing at run time imports this package (it pulls in scikit-learn); ``geosigns detect`` only loads the
model files it writes. ``recipe`` is the one entry point for a detector (``geosigns train forest`` and the
shipped model's build): ``detector`` (forest + head), ``mining`` (hard negatives), ``gate`` (the window
gate), ``thresholds`` (t_c by best F1). Beside it: ``gtsrb`` (GTSRB readers), ``feature_net`` (CNN^F on
GTSRB), ``examples`` (example sets from crops, box CSVs and backgrounds), ``synth`` (rendered training
scenes, GTSDB readers), ``default_model`` (the shipped model's data).
"""
