"""Training the detector: the feature network on GTSRB, forest + head from few examples, the window gate.

Nothing at run time imports this package (it pulls in scikit-learn); ``geosigns detect`` only loads the
model files it writes. Modules: ``gtsrb`` (GTSRB readers), ``feature_net`` (CNN^F on GTSRB),
``examples`` (example sets from crops, box CSVs and backgrounds), ``synth`` (rendered training scenes),
``detector`` (forest + head, ``geosigns train forest``), ``gate`` (the window gate).
"""
