"""Studies: experiments that chain generation, training and evaluation (`farm study NAME`)."""
