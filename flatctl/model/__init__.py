"""What a problem is made of: references, costs, barriers and the numeric helpers under them."""
