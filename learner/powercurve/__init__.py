"""The measured power curve: IEC method of bins, AEP, the model's steady curves, `bench powercurve`."""
