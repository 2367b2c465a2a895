"""Push the hand (20 N for 0.2 s) in the middle of a drawing: the field is evaluated at the
measured state, so the hand returns to the demonstrated path and reaches the target."""

from _common import main

if __name__ == "__main__":
    main("push_recovery", __doc__)
