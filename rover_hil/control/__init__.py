"""Pure control: paths, feedback law, feed-forward, merged and baseline controllers."""
