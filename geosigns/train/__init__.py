"""Training the detector: the feature network on GTSRB, the few-shot forest + head, the trained detector.

Nothing at run time imports this package (it pulls in scikit-learn); ``geosigns detect`` only loads the
model files it writes. Two recipes make a detector: ``finetune`` (``geosigns train finetune``, the shipped
model: CNN^F and a head trained together on ``windows`` of many boxed frames, mining, box rules and t_c on
validation) and ``recipe`` (``geosigns train forest``, the paper's few-shot path): ``detector`` (forest +
head), ``mining`` (hard negatives), ``gate`` (the window gate), ``thresholds`` (t_c by best F1, the box
rules). Beside them: ``gtsrb`` (GTSRB readers), ``feature_net`` (CNN^F on GTSRB), ``examples`` (example
sets from crops, box CSVs and backgrounds), ``synth`` (rendered training scenes, GTSDB readers),
``default_model`` (the shipped models' data).
"""
