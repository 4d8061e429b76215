def test_a_bar_charts_long_labels_stay_left_of_their_bars(tmp_path):
    import cv2
    import numpy as np

    from reports.figures import FONT, bar_chart

    label = "detector.perturbed_rotation_deg = 12"
    img = cv2.imread(str(bar_chart(tmp_path / "b.png", [label, "short"], [80.0, 40.0], "t", "{:.0f} %",
                                   [60.0, 20.0], [90.0, 60.0])))
    bar = np.all(img == (180, 110, 40), axis=2)  # the bars' colour (BGR)
    first_bar_column = np.nonzero(bar.any(axis=0))[0].min()
    assert first_bar_column > cv2.getTextSize(label, FONT, 0.45, 1)[0][0] + 8  # the label's width as drawn
